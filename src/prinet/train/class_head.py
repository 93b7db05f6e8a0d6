"""The class head's own stage: fitted after the position training, over the best checkpoint's frozen latents.

A run with classes (``ModelConfig.classes``) trains its position model as one without, bit for bit (the class
head reads detached inputs and is not in the position loss), then fits the head alone: the class inputs of the
training and validation samples are computed once with the trained model in eval mode (what the edge would send:
:meth:`~prinet.models.network.LocalizationModel.class_input`), and the small MLP is trained on them with Adam
and cross-entropy, keeping the step with the lowest validation cross-entropy. The inputs are standardised with
the training statistics while fitting, and the standardisation is folded into the first layer afterwards, so
the deployed head reads the raw inputs.

Why its own stage, measured on held-out flights (docs/accuracy.md, "Classification"): with a cross-entropy term
beside the position losses the head trains only as long as the position's early stopping lets it (stage 2's best
epoch was its first, 45 steps, with or without the term) and reached 28-45 % per frame, pulling the shared latent
besides; the head fitted on its own over the frozen class cue reaches 84.1 %, and costs the position nothing.

Shapes: inputs (N, D); labels (N,) int64, the class's index in ``classes`` (-1: unknown)
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.data import DataLoader

from prinet.models import LocalizationModel
from prinet.preprocess.cache import Cache
from prinet.preprocess.dataset import CacheDataset, collate_batches

log = logging.getLogger(__name__)
EVAL_EVERY = 100  # steps between validations
PATIENCE = 500  # steps without a lower validation cross-entropy before the fit stops
BATCH_SIZE = 64
LR = 1e-3


@contextmanager
def one_thread() -> Iterator[None]:
    """Run torch on one thread inside: a 6-64-C MLP's kernels are too small to share, and two spin-waiting threads
    on a busy CPU made the 2000-step fit 1.6 s -> 108 s (bench/instants.py saw the same for the tracker)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def class_indices(class_id: Tensor, classes: tuple[int, ...]) -> Tensor:
    """Each class label of ``class_id`` as its index in ``classes`` (-1 where unknown or not listed).
    Shapes: (B,) -> (B,) int64"""
    out = torch.full_like(class_id, -1, dtype=torch.int64)
    for i, c in enumerate(classes):
        out[class_id == c] = i
    return out


def class_inputs(model: LocalizationModel, cache: Cache, indices: np.ndarray) -> tuple[Tensor, Tensor]:
    """The class head's inputs of cache samples ``indices`` under ``model`` (eval mode) and their labels."""
    model.eval()
    loader = DataLoader(CacheDataset(cache, indices), batch_size=128, collate_fn=collate_batches)
    inputs, labels = [], []
    with torch.inference_mode():
        for batch in loader:
            inputs.append(model.class_input(model.encode(batch)))
            labels.append(class_indices(batch.class_id, model.cfg.classes))
    width = model.class_input_dim
    if not inputs:
        return torch.zeros(0, width), torch.zeros(0, dtype=torch.int64)
    return torch.cat(inputs).float(), torch.cat(labels)


def fit_class_head(
    model: LocalizationModel,
    cache: Cache,
    train_indices: np.ndarray,
    val_indices: np.ndarray,
    steps: int,
    seed: int = 0,
) -> dict:
    """Fit ``model.class_head`` in place (:func:`train_head`) on the class inputs of the samples ``train_indices``,
    validated on ``val_indices``; returns what it did."""
    if model.class_head is None:
        raise ValueError("fit_class_head: the model has no class head (ModelConfig.classes is empty)")
    x, y = class_inputs(model, cache, train_indices)
    if not (y >= 0).any():
        raise ValueError(
            f"{cache.root}: no training sample carries a class the run knows ({model.cfg.classes})"
        )
    xv, yv = class_inputs(model, cache, val_indices)
    result = train_head(model.class_head, x[y >= 0], y[y >= 0], xv[yv >= 0], yv[yv >= 0], steps, seed)
    log.info("class head: %s", result)
    return result


def train_head(
    head: nn.Module, x: Tensor, y: Tensor, xv: Tensor, yv: Tensor, steps: int, seed: int = 0
) -> dict:
    """Train ``head`` (an :class:`~prinet.models.heads.MLPHead`, re-initialised from ``seed``) on inputs ``x`` and
    labels ``y`` for at most ``steps`` Adam steps, keeping the step with the lowest cross-entropy on ``xv``, ``yv``
    (validated every ``EVAL_EVERY`` steps, stopped ``PATIENCE`` steps after the best; the last step without
    validation samples); the inputs are standardised with ``x``'s statistics and the standardisation is folded
    into the first layer at the end. Returns ``steps``, ``stopped_step``, ``best_step``, the sample counts and the
    validation accuracy and cross-entropy (``None`` without validation samples). Shapes: x (N, D), y (N,) class indices."""
    with torch.random.fork_rng():  # a fresh head, whatever it held: the fit depends on the data and seed only
        torch.manual_seed(seed)
        for layer in (head.fc1, head.fc2):
            layer.reset_parameters()
    mean, std = x.mean(dim=0), x.std(dim=0, unbiased=False)  # (D,)
    # a constant input (a dead feature) is left unscaled: folded, 1 / 1e-6 would blow up any test-time change
    std = torch.where(std > 1e-3, std, torch.ones_like(std))
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.Adam(head.parameters(), lr=LR)
    best: dict = {"loss": float("inf"), "step": steps, "accuracy": None, "state": None}
    step = 0
    with one_thread():
        while step < steps and (best["state"] is None or step - best["step"] < PATIENCE):
            step += 1
            rows = torch.randint(0, len(y), (min(BATCH_SIZE, len(y)),), generator=generator)
            loss = F.cross_entropy(head((x[rows] - mean) / std), y[rows])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if len(yv) and (step % EVAL_EVERY == 0 or step == steps):
                with torch.no_grad():
                    logits = head((xv - mean) / std)
                    val = float(F.cross_entropy(logits, yv))
                if val < best["loss"]:
                    accuracy = float((logits.argmax(dim=1) == yv).float().mean())
                    state = {k: v.clone() for k, v in head.state_dict().items()}
                    best = {"loss": val, "step": step, "accuracy": accuracy, "state": state}
    if best["state"] is not None:
        head.load_state_dict(best["state"])
    with torch.no_grad():  # fold the standardisation into the first layer: W (x - m) / s + b
        weight = head.fc1.weight / std
        head.fc1.bias -= weight @ mean
        head.fc1.weight.copy_(weight)
    return {
        "steps": steps,
        "stopped_step": step,
        "best_step": best["step"],
        "train_samples": int(len(y)),
        "val_samples": int(len(yv)),
        "val_accuracy": best["accuracy"],
        "val_cross_entropy": best["loss"] if len(yv) else None,
    }


__all__ = ["class_indices", "class_inputs", "fit_class_head", "train_head"]
