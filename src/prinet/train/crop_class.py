"""The crop classifier's own stage and file: fitted on a run's training crops, kept in ``RUN/crop_classifier.pt``.

:class:`~prinet.models.crop_class.CropClassifier` is trained with AdamW and cross-entropy on the left and right
crops of the training samples, both views under one random flip / quarter turn (a drone seen from below under
another yaw) and one brightness scale, its learning rate annealed to zero over the fit (cosine), and ends with
its batch-norm statistics recomputed over the plain training crops (the running averages of the last augmented
batches are one more draw of noise). It keeps its last epoch: picking an epoch by the validation cross-entropy
while the rate is high picked one draw of a curve that swings 10-20 points from epoch to epoch
(docs/accuracy.md, "Classification"). Beside it, the shade classifier (:mod:`prinet.models.shade`: the drone's
darkest level against its sky, given the sky's colour and the box's size) is fitted in closed form on the same
training frames (:func:`fit_shade_classifier`) and kept in the same file. Then the two weights beside the size
(the crops' ``1 / temperature`` and the shade's ``weight``, a grid from 0 each, searched together) are the ones
under which their probabilities times the size classifier's are most likely on the validation frames
(:func:`size_log_posterior`): each cue counts for what it adds to the size and the other (the two read the same
pixels), and a cue that adds nothing (a 2-px drone's dot mostly repeats its size) counts for nothing.
It reads the cache, not the position model, so a two-stage run copies its image stage's file instead of fitting
a second (:func:`crop_stage`). The client (``predict``, ``edge``, the evaluations) runs it beside the model.

Shapes: probabilities (N, C) in the order of the classifier's ``classes``
"""

from __future__ import annotations

import logging
import math
import shutil
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from prinet.models.crop_class import PARTS, CropClassifier
from prinet.models.shade import N_COVARIATES, N_CUES, N_FEATURES, ShadeClassifier, shade_cues
from prinet.preprocess.cache import Cache
from prinet.preprocess.dataset import CacheDataset, NoiseConfig
from prinet.storage import FormatError, atomic_path
from prinet.track.classes import Appearance
from prinet.train.baselines import fit_baselines, predict_baselines
from prinet.train.class_head import class_indices
from prinet.train.size_class import angular_size, fit_size_classifier, log_size_at, unpublished

log = logging.getLogger(__name__)
CROP_CLASSIFIER_FILE = "crop_classifier.pt"
FORMAT, VERSION = "prinet-crop-classifier", 2
#: Versions read: 1 has no shade classifier.
READ_VERSIONS = (1, 2)
BATCH_SIZE = 64
LR, WEIGHT_DECAY = 1e-3, 1e-3
#: The crop classifier's weight beside the size, ``1 / temperature`` (0: it says nothing), the grid of its fit.
WEIGHTS = np.concatenate([[0.0], np.exp(np.linspace(math.log(0.02), math.log(2.0), 61))])


def size_log_posterior(
    cache: Cache, train_indices: np.ndarray, val_indices: np.ndarray, classes
) -> torch.Tensor:
    """What the crops are weighed beside: the log of the size classifier's one-frame posterior of samples
    ``val_indices`` at ``lidar_cluster``'s depth (both fitted on ``train_indices``, the evaluations' baselines), 0
    where there is no depth or no published size. Shapes: -> (N, C)."""
    out = torch.zeros(len(val_indices), len(classes))
    if unpublished(classes) or not len(val_indices):
        return out
    size = fit_size_classifier(cache, train_indices, classes)
    found = predict_baselines(fit_baselines(cache, train_indices), cache, val_indices, NoiseConfig())
    bbox = cache.read(val_indices, ("bbox",))["bbox"]
    log_size = log_size_at(
        angular_size(bbox, cache.rectified_left), found["lidar_cluster"], cache.rect_from_lidar
    )
    sized = (found["reason"] < 0) & np.isfinite(log_size)
    if sized.any():
        post = size.posterior(log_size[sized], np.ones(int(sized.sum())))
        out[torch.from_numpy(sized)] = torch.from_numpy(np.log(np.maximum(post, 1e-12))).float()
    return out


def _crops(cache: Cache, indices: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    rows = cache.read(indices, ("left", "right"))
    return torch.from_numpy(rows["left"]), torch.from_numpy(rows["right"])  # uint8 (N, 3, H, W)


def _shade_cues(cache: Cache, indices: np.ndarray, crops=None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`shade_cues` of samples ``indices`` (their plain crops, or ``crops`` as read), 256 at a time."""
    left, right = _crops(cache, indices) if crops is None else crops
    angle = angular_size(cache.read(indices, ("bbox",))["bbox"].astype(np.float64), cache.rectified_left)
    parts = [
        shade_cues(left[i : i + 256].numpy() / 255.0, right[i : i + 256].numpy() / 255.0, angle[i : i + 256])
        for i in range(0, len(angle), 256)
    ]
    if not parts:
        return np.zeros((0, N_FEATURES)), np.zeros((0, N_COVARIATES))
    return np.concatenate([f for f, _ in parts]), np.concatenate([c for _, c in parts])


def fit_shade_classifier(cache: Cache, train_indices: np.ndarray, classes) -> ShadeClassifier | None:
    """The :class:`ShadeClassifier` of ``classes`` fitted on training samples ``train_indices`` of ``cache`` (their
    flights its flight spread); ``None`` where a class has fewer than 2 training flights."""
    train_indices = np.asarray(train_indices)
    features, covariates = _shade_cues(cache, train_indices)
    ids = cache.column("class_id").astype(np.int64)[train_indices]
    try:
        return ShadeClassifier.fit(classes, features, covariates, ids, cache.sequences[train_indices])
    except ValueError as exc:
        log.info("no shade classifier: %s", exc)
        return None


def _logits(net: CropClassifier, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """Eval-mode logits of uint8 crops (N, 3, H, W), 256 at a time. Shapes: -> (N, C)."""
    net.eval()
    parts = [torch.zeros(0, len(net.classes))]
    with torch.inference_mode():
        for i in range(0, len(left), 256):
            parts.append(net(left[i : i + 256].float() / 255, right[i : i + 256].float() / 255))
    net.train()
    return torch.cat(parts)


def _augment(
    left: torch.Tensor, right: torch.Tensor, g: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Both views under one of the 8 flips and quarter turns, and one brightness scale in [0.8, 1.2] per sample."""
    turns, flip = (int(v) for v in torch.randint(0, 4, (2,), generator=g))
    scale = 0.8 + 0.4 * torch.rand(len(left), 1, 1, 1, generator=g)
    out = []
    for view in (left, right):
        view = torch.rot90(view.float() / 255, turns, dims=(2, 3))
        view = view.flip(3) if flip % 2 else view
        out.append((view * scale).clamp(0.0, 1.0))
    return out[0], out[1]


def _settle_batch_norm(net: CropClassifier, cache: Cache, indices: np.ndarray) -> None:
    """Set ``net``'s batch-norm running statistics to their plain averages over the un-augmented crops of samples
    ``indices``, read 256 at a time (what an eval-mode forward then normalises by)."""
    norms = {m: m.momentum for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)}
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # a cumulative average over the batches below
    net.train()
    with torch.no_grad():
        for i in range(0, len(indices), 256):
            left, right = _crops(cache, indices[i : i + 256])
            net(left.float() / 255, right.float() / 255)
    for m, momentum in norms.items():
        m.momentum = momentum


def fit_crop_classifier(
    cache: Cache, train_indices: np.ndarray, val_indices: np.ndarray, classes, epochs: int, seed: int = 0
) -> tuple[CropClassifier, dict]:
    """A :class:`CropClassifier` of ``classes`` trained on the samples ``train_indices`` for ``epochs`` epochs,
    its weight beside the size fitted on ``val_indices`` (without validation samples: weight 1); returns it and
    what the fit did (``val_accuracy_by_epoch``: its learning curve on the validation frames, for the record)."""
    classes = tuple(int(c) for c in classes)
    class_id = torch.from_numpy(cache.column("class_id").astype(np.int64))
    y = class_indices(class_id[train_indices], classes)
    yv = class_indices(class_id[val_indices], classes)
    train_indices, y = np.asarray(train_indices)[(y >= 0).numpy()], y[y >= 0]
    val_indices, yv = np.asarray(val_indices)[(yv >= 0).numpy()], yv[yv >= 0]
    if not len(y):
        raise ValueError(f"{cache.root}: no training sample carries a class of {list(classes)}")
    per_epoch = max(1, math.ceil(len(y) / BATCH_SIZE))
    # read once: every epoch's learning curve and the weight read them
    val_crops = _crops(cache, val_indices) if len(yv) else None
    curve = []
    # the initial weights and the dropout's masks under the seed: the same fit for the same seed
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        net = CropClassifier(classes)
        g = torch.Generator().manual_seed(seed)
        optimizer = torch.optim.AdamW(net.parameters(), lr=LR, weight_decay=WEIGHT_DECAY)
        schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max(1, epochs * per_epoch))
        for _ in range(epochs):
            for _ in range(per_epoch):
                rows = torch.randint(0, len(y), (min(BATCH_SIZE, len(y)),), generator=g)
                left, right = _crops(cache, train_indices[rows.numpy()])
                loss = F.cross_entropy(net(*_augment(left, right, g)), y[rows])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                schedule.step()
            if len(yv):
                curve.append(float((_logits(net, *val_crops).argmax(1) == yv).float().mean()))
    _settle_batch_norm(net, cache, train_indices)
    net.shade = fit_shade_classifier(cache, train_indices, classes)
    accuracy = cross_entropy = None
    shade_weight = None if net.shade is None else 1.0
    if len(yv):
        logits = _logits(net, *val_crops)
        base = size_log_posterior(cache, train_indices, val_indices, classes)
        shade = torch.zeros_like(base)
        if net.shade is not None:
            shade = torch.from_numpy(
                net.shade.log_likelihood(*_shade_cues(cache, val_indices, val_crops))
            ).float()
        # both weights at once: the shade and the crops read the same pixels, so each counts for what it adds
        shade_grid = WEIGHTS if net.shade is not None else np.zeros(1)
        losses = np.array(
            [[float(F.cross_entropy(base + v * shade + w * logits, yv)) for w in WEIGHTS] for v in shade_grid]
        )
        i, j = np.unravel_index(int(np.argmin(losses)), losses.shape)
        weight = float(WEIGHTS[j])
        net.temperature.fill_(1.0 / weight if weight > 0 else math.inf)
        if net.shade is not None:
            net.shade.weight = shade_weight = float(shade_grid[i])
        accuracy, cross_entropy = float((logits.argmax(1) == yv).float().mean()), float(losses[i, j])
    net.eval()
    fit = {
        "epochs": epochs,
        "steps_per_epoch": per_epoch,
        "train_samples": int(len(y)),
        "val_samples": int(len(yv)),
        "val_accuracy": accuracy,
        "val_cross_entropy": cross_entropy,
        "val_accuracy_by_epoch": curve,
        "weight": 1.0 / float(net.temperature),
        "shade_weight": shade_weight,
    }
    log.info("crop classifier: %s", {k: v for k, v in fit.items() if k != "val_accuracy_by_epoch"})
    return net, fit


def _probs_of_parts(
    net: CropClassifier, cache: Cache, indices: np.ndarray, noise, readings
) -> tuple[list[np.ndarray], np.ndarray | None]:
    """:meth:`CropClassifier.combine` of samples ``indices`` for each ``(parts, weighted)`` of ``readings``, the
    crops read and their cues scored once, 256 at a time, under ``noise`` as :class:`CacheDataset` reads them;
    and their shade cues (``None`` without a shade classifier). Shapes: (N,) -> each (N, C), (N, 9) float64."""
    data = CacheDataset(cache, indices, noise=noise or NoiseConfig())
    out = [[np.zeros((0, len(net.classes)))] for _ in readings]
    shade = [np.zeros((0, N_CUES))]
    for start in range(0, len(data), 256):
        batch = data.__getitems__(list(range(start, min(start + 256, len(data)))))
        angle = angular_size(batch.bbox.double().numpy(), cache.rectified_left)
        scores = net.cue_scores(batch.left, batch.right, angle)
        for (parts, weighted), probs in zip(readings, out):
            probs.append(net.combine(scores, parts, weighted).numpy())
        if "shade_cues" in scores:
            shade.append(scores["shade_cues"].numpy())
    return [np.concatenate(probs) for probs in out], None if net.shade is None else np.concatenate(shade)


def crop_probs(
    net: CropClassifier,
    cache: Cache,
    indices: np.ndarray,
    noise: NoiseConfig | None = None,
    parts: tuple[str, ...] = PARTS,
) -> np.ndarray:
    """The classifier's probabilities of samples ``indices`` (:meth:`CropClassifier.probs`, the cues ``parts``),
    their crops under ``noise`` (the evaluation's occlusion squares; default none) as :class:`CacheDataset`
    reads them. Shapes: (N,) -> (N, C) float64."""
    return _probs_of_parts(net, cache, indices, noise, [(parts, True)])[0][0]


def crop_cues(
    net: CropClassifier, cache: Cache, indices: np.ndarray, noise: NoiseConfig | None = None
) -> tuple[Appearance, dict[str, np.ndarray]]:
    """In one pass over the crops: the classifier's reading of them (an :class:`~prinet.track.classes.Appearance`:
    the crops' probabilities at their weight, and the shade's cues with its evidence, where it has one; per
    frame, :func:`crop_probs`), and each cue's own reading alone, at weight 1 (``crop``: its network; ``shade``:
    its likelihoods), for the reports: a cue weighed 0 beside the size says nothing in the first, and what it
    reads is still worth knowing. Shapes: (N,) -> (N, C) and (N, 9), each (N, C) float64."""
    names = {"crop": ("crops",), **({"shade": ("shade",)} if net.shade is not None else {})}
    readings = [(("crops",), True)] + [(parts, False) for parts in names.values()]
    (probs, *alone), shade = _probs_of_parts(net, cache, indices, noise, readings)
    appearance = Appearance(probs, shade, None if net.shade is None else net.shade.log_evidence)
    return appearance, dict(zip(names, alone))


def save_crop_classifier(path: str | Path, net: CropClassifier, fit: Mapping) -> None:
    """Write ``net`` and its fit summary to ``path`` atomically."""
    blob = {
        "format": FORMAT,
        "version": VERSION,
        "classes": list(net.classes),
        "fit": dict(fit),
        "state_dict": net.state_dict(),
        "shade": None if net.shade is None else net.shade.to_dict(),
    }
    with atomic_path(path) as tmp:
        torch.save(blob, tmp)


def read_crop_classifier(path: str | Path) -> CropClassifier:
    """The classifier of file ``path`` (eval mode); a missing, truncated or foreign file is an error naming it."""
    path = Path(path)
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise FormatError(f"{path}: missing") from None
    except Exception as exc:  # torch raises several types for a truncated or foreign file
        raise FormatError(
            f"{path}: unreadable crop classifier, truncated or corrupt ({type(exc).__name__})"
        ) from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT or blob.get("version") not in READ_VERSIONS:
        raise FormatError(f"{path}: not a {FORMAT} file of version {' or '.join(map(str, READ_VERSIONS))}")
    net = CropClassifier(tuple(int(c) for c in blob["classes"]))
    try:
        net.load_state_dict(blob["state_dict"])
    except (RuntimeError, KeyError, TypeError) as exc:
        raise FormatError(f"{path}: its weights do not fit a crop classifier ({exc})") from None
    if blob.get("shade") is not None:
        try:
            net.shade = ShadeClassifier.from_dict(blob["shade"], str(path))
        except ValueError as exc:
            raise FormatError(str(exc)) from None
        if net.shade.classes != net.classes:
            raise FormatError(
                f"{path}: shade classes {list(net.shade.classes)}, the crops' {list(net.classes)}"
            )
    return net.eval()


def run_crop_classifier(run: str | Path, classes) -> CropClassifier | None:
    """The run's crop classifier (``RUN/crop_classifier.pt``), ``None`` where it has none; one of other classes
    than the run's (``classes``) is an error."""
    path = Path(run) / CROP_CLASSIFIER_FILE
    if not path.is_file():
        return None
    net = read_crop_classifier(path)
    if net.classes != tuple(classes):
        raise FormatError(f"{path}: classes {list(net.classes)}, the run's are {list(classes)}")
    return net


def crop_stage(
    out: Path, cache: Cache, indices: Mapping[str, np.ndarray], classes, epochs: int, seed: int, source=None
) -> dict | None:
    """The crop classifier of run ``out``: copied from the stage-1 run ``source`` where that has one of the same
    classes (it read the same training crops), else fitted (:func:`fit_crop_classifier`) and written. Returns
    its fit summary (``copied_from`` set where copied); ``None`` without classes or with ``epochs`` 0."""
    if not classes or epochs == 0:
        return None
    target = Path(out) / CROP_CLASSIFIER_FILE
    if source is not None and run_crop_classifier(source, classes) is not None:
        with atomic_path(target) as tmp:
            shutil.copyfile(Path(source) / CROP_CLASSIFIER_FILE, tmp)
        return {"copied_from": str(source)}
    net, fit = fit_crop_classifier(cache, indices["train"], indices["val"], classes, epochs, seed)
    save_crop_classifier(target, net, fit)
    return fit


__all__ = [
    "CROP_CLASSIFIER_FILE",
    "crop_cues",
    "crop_probs",
    "crop_stage",
    "fit_crop_classifier",
    "fit_shade_classifier",
    "read_crop_classifier",
    "run_crop_classifier",
    "save_crop_classifier",
    "size_log_posterior",
]
