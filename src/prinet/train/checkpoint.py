"""Checkpoints of a run: atomic ``best.ckpt`` / ``last.ckpt`` writing, and safe reading (``weights_only=True``).

A checkpoint is Lightning's dict (``state_dict``, optimizer and loop states, callback states) plus a
``"prinet"`` entry of plain data (:class:`~prinet.train.records.CheckpointMeta`: model name and config,
training config, target normalisation), so it needs no pickled classes and loads with
``torch.load(..., weights_only=True)``. Every write goes to a temporary file in the same folder, is flushed
to disk, and is renamed over the old file (:mod:`prinet.storage`): a process killed mid-write leaves the
previous checkpoint intact.
"""

from __future__ import annotations

import dataclasses
import math
import pickle
import zipfile
from pathlib import Path

import lightning.pytorch as pl
import torch
from torch import Tensor

from prinet.models import LocalizationModel, ModelConfig, build_model
from prinet.storage import FormatError, commit, temporary_path
from prinet.train.records import CheckpointMeta, checkpoint_meta
from prinet.train.targets import TargetSpace

MONITOR = "val_loss"
BEST, LAST = "best.ckpt", "last.ckpt"


class RunCheckpoint(pl.Callback):
    """After every validation: ``last.ckpt`` (everything needed to resume); when ``val_loss`` improved:
    ``best.ckpt`` (weights, normalisation and metadata only: no optimizer state, a third of the size).

    Its state (best score, epoch, step and the validation metrics at the best epoch) travels inside each
    checkpoint, so a resumed run keeps comparing against the true best.
    """

    def __init__(self, run_dir: str | Path) -> None:
        self.run_dir = Path(run_dir)
        self.best_score = math.inf
        self.best_epoch = -1
        self.best_step = -1
        self.best_metrics: dict[str, float] = {}
        self._saved_step = -1

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.sanity_checking:
            return
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val_")}
        if MONITOR not in metrics:
            raise ValueError(f"RunCheckpoint: validation logged no {MONITOR!r} (found {sorted(metrics)})")
        improved = metrics[MONITOR] < self.best_score
        if improved:
            self.best_score, self.best_metrics = metrics[MONITOR], metrics
            self.best_epoch, self.best_step = trainer.current_epoch, trainer.global_step
        # best first: a last.ckpt whose state names a best epoch always has that best.ckpt beside it (a run
        # killed between the two writes resumed with no best.ckpt, and none was ever written)
        if improved:
            self.save(trainer, BEST, weights_only=True)
        self.save(trainer, LAST)

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if self._saved_step != trainer.global_step:  # stopped by max_steps between validations
            self.save(trainer, LAST)

    def save(self, trainer: pl.Trainer, name: str, weights_only: bool = False) -> None:
        """``trainer.save_checkpoint`` into a temporary file, then rename (rank 0 writes; all ranks call)."""
        final = self.run_dir / name
        tmp = temporary_path(final)
        trainer.save_checkpoint(tmp, weights_only=weights_only)
        if trainer.is_global_zero:
            commit(tmp, final, fsync=True)
        trainer.strategy.barrier("RunCheckpoint.save")
        if name == LAST:
            self._saved_step = trainer.global_step

    def state_dict(self) -> dict:
        return {
            "best_score": self.best_score,
            "best_epoch": self.best_epoch,
            "best_step": self.best_step,
            "best_metrics": dict(self.best_metrics),
        }

    def load_state_dict(self, state_dict: dict) -> None:
        self.best_score = float(state_dict["best_score"])
        self.best_epoch, self.best_step = int(state_dict["best_epoch"]), int(state_dict["best_step"])
        self.best_metrics = dict(state_dict["best_metrics"])


def read_checkpoint(path: str | Path) -> dict:
    """A prinet checkpoint as a dict (``weights_only=True``); a missing, truncated or foreign file is a
    ``ValueError`` naming it. Its metadata is checked here; read it typed with :func:`read_meta`."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such checkpoint file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"{path}: unreadable checkpoint, truncated or corrupt ({first})") from None
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("prinet"), dict) or "state_dict" not in ckpt:
        raise FormatError(f"{path}: not a prinet checkpoint (no 'prinet' metadata / state_dict)")
    checkpoint_meta(ckpt["prinet"], path)
    return ckpt


def read_meta(ckpt: dict, path: str | Path) -> CheckpointMeta:
    """The typed ``"prinet"`` metadata of a checkpoint read by :func:`read_checkpoint` from ``path``."""
    return checkpoint_meta(ckpt["prinet"], path)


def model_state(ckpt: dict) -> dict[str, Tensor]:
    """The model's own state dict inside a Lightning checkpoint (keys without the ``model.`` prefix)."""
    return {k[len("model.") :]: v for k, v in ckpt["state_dict"].items() if k.startswith("model.")}


@dataclasses.dataclass(frozen=True)
class LoadedModel:
    """A model restored from a checkpoint, in eval mode, with the target space it predicts in.

    Shapes: target_mean, target_std (3,) metres, in the target space's coordinates.
    """

    model: LocalizationModel
    name: str
    config: ModelConfig
    target_space: TargetSpace
    meta: CheckpointMeta

    @property
    def target_mean(self) -> Tensor:
        return torch.tensor(self.target_space.mean, dtype=torch.float32)

    @property
    def target_std(self) -> Tensor:
        return torch.tensor(self.target_space.std, dtype=torch.float32)

    def predict_m(self, batch) -> Tensor:
        """Predicted positions in metres (LiDAR frame) for a :class:`prinet.models.Batch`. Shapes: -> (B, 3)."""
        return self.target_space.decode(self.model(batch), batch.require("bbox", "the target space"))


def write_state(path: str | Path, model: LocalizationModel, names: tuple[str, ...]) -> None:
    """Replace the state-dict entries ``names`` (``"image_head.prior.trust"``, ``"class_head.fc1.weight"``) of
    checkpoint ``path`` with ``model``'s, atomically (a temporary file, then rename)."""
    path = Path(path)
    ckpt = read_checkpoint(path)
    own = model.state_dict()
    for name in names:
        ckpt["state_dict"]["model." + name] = own[name].detach().cpu().clone()
    tmp = temporary_path(path)
    torch.save(ckpt, tmp)
    commit(tmp, path, fsync=True)


def load_model(path: str | Path) -> LoadedModel:
    """Rebuild the model of a checkpoint (weights from the file; ``pretrained`` is not re-fetched)."""
    ckpt = read_checkpoint(path)
    meta = read_meta(ckpt, path)
    cfg = dataclasses.replace(meta.model_config, pretrained=None, variant=None)
    model = build_model(meta.model, cfg)
    try:
        model.load_state_dict(model_state(ckpt))
    except RuntimeError as exc:
        raise ValueError(
            f"{path}: weights do not fit model {meta.model!r}: {str(exc).splitlines()[0]}"
        ) from None
    model.eval()
    return LoadedModel(model, meta.model, model.cfg, checkpoint_target_space(meta), meta)


def checkpoint_target_space(meta: CheckpointMeta) -> TargetSpace:
    """The target space of a checkpoint; one written before target spaces existed regressed LiDAR-frame
    positions standardised with its ``target_mean`` / ``target_std``."""
    if meta.target_space is not None:
        return meta.target_space
    return TargetSpace("lidar", meta.target_mean, meta.target_std)
