"""The records a training run leaves, as frozen dataclasses loaded strictly: every reader goes through here.

- :class:`RunRecord`: a run directory's ``config.json`` (model, training config, data, split, stage-1 init,
  optimizer groups, hardware, provenance; ``cv`` for a cross-validation run).
- :class:`CheckpointMeta`: the ``"prinet"`` entry of every ``best.ckpt`` / ``last.ckpt``.
- :class:`EvalResult`: what ``prinet evaluate`` writes (``RUN/eval/<tag>.json``).

Each carries a format name and version. Reading checks them first (another kind of file, or a run written
by an older prinet, is refused with one line naming the file and both versions), then fills the dataclass
with :func:`prinet.config.from_dict`: an unknown or missing key is an error naming the file and the key.
Nothing outside this module reads these files by string key.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from prinet.config import ConfigError, from_dict, to_dict
from prinet.data.splits import RunSplit
from prinet.models.config import ModelConfig
from prinet.preprocess.dataset import NoiseConfig
from prinet.storage import FormatError, check_format, read_json, read_versioned_json, write_json
from prinet.train.config import HardwareConfig, TrainConfig
from prinet.train.targets import TargetSpace

RUN_FORMAT, RUN_VERSION = "prinet-run", 12
CHECKPOINT_FORMAT, CHECKPOINT_VERSION = "prinet-checkpoint", 12
#: What older runs and checkpoints were trained with, by the version that lacks it: reading one fills in
#: exactly that (never today's defaults). Version 1 predates target spaces, AdamW and schedules (LiDAR-frame
#: positions, Adam at a constant rate); versions 1 and 2 predate training-time point dropout; versions 1 to 3
#: predate frame splits (they split by sequence; their RunSplit's ``by`` default says so); versions 1 to 4 fine-tuned
#: every copied module (no ``freeze_copied``); versions 1 to 6 trained stage 2 for the default 400 steps of stage 1
#: (no ``fusion_max_steps``); versions 1 to 7 trained on every sample of their cache, the empty views of one
#: built with ``--keep-no-points`` too (no ``empty_views``); versions 1 to 8 had no training-time occlusion, versions 1 to 9 no classification (``class_steps``), versions 1 to 11 no crop classifier (``crop_epochs``). :data:`OLD_MODEL` does the same for the model config: versions 1 to 5
#: predate ``stereo_box`` (their box MLP read the left box alone), versions 1 to 6 ``geo_stats``, ``depth_prior`` and
#: ``gated_base``, versions 1 to 8 ``empty_fallback`` and ``box_prior``, versions 1 to 9 ``classes``, versions 1 to
#: 10 ``fill_black``.
OLD_TRAIN = {
    1: {"target": "lidar", "optimizer": "adam", "schedule": "constant"},
    2: {"point_dropout": 0.0, "fusion_point_dropout": 0.0},
    3: {"split_by": "sequence"},
    4: {"freeze_copied": False},
    5: {},
    6: {"fusion_max_steps": 400},
    7: {"empty_views": True},
    8: {"occlusion": 0.0, "fusion_occlusion": 0.0},
    9: {"class_steps": 0},
    10: {},
    11: {"crop_epochs": 0},
}
OLD_MODEL = {
    5: {"stereo_box": False},
    6: {"geo_stats": False, "depth_prior": False, "gated_base": False},
    8: {"empty_fallback": False, "box_prior": False},
    9: {"classes": []},
    10: {"fill_black": False},
}
EVAL_FORMAT, EVAL_VERSION = "prinet-eval", 1
CONFIG = "config.json"


@dataclass(frozen=True)
class ModelRecord:
    """The trained variant: registry ``name``, its full ``config`` and its parameter count."""

    name: str
    config: ModelConfig
    parameters: int


@dataclass(frozen=True)
class DataRecord:
    """The cache a run trained on: path, config hash, geometric channels, samples, samples per split part."""

    cache: str
    cache_hash: str | None
    channels: tuple[str, ...]
    samples: int
    counts: dict[str, int]


@dataclass(frozen=True)
class Stage1Source:
    """One stage-1 checkpoint a fusion run copied encoder weights from."""

    checkpoint: str
    model: str
    keys: int


@dataclass(frozen=True)
class InitRecord:
    """Where the initial weights came from: ``sources`` per stage-1 role, and the copied state-dict keys."""

    sources: dict[str, Stage1Source]
    copied_keys: tuple[str, ...]


@dataclass(frozen=True)
class GroupRecord:
    """One optimizer parameter group: its learning rate, tensor count and parameter count."""

    lr: float
    tensors: int
    parameters: int


@dataclass(frozen=True)
class OptimizerRecord:
    """``Adam`` or ``AdamW``, its weight decay, its learning-rate ``schedule`` and the parameter groups."""

    name: str
    weight_decay: float
    groups: dict[str, GroupRecord]
    schedule: str = "constant"  # runs written before schedules existed trained at a constant rate


@dataclass(frozen=True)
class GitRecord:
    revision: str
    dirty: bool


@dataclass(frozen=True)
class CVRecord:
    """A cross-validation parent run: fold count, the picked fold, its fold runs and the folds' validation
    summary (``{metric: {"mean", "std", "n"}}``)."""

    n_folds: int
    selected: int
    stages: bool
    fold_runs: tuple[str, ...]
    val_summary: dict[str, dict[str, Any]]


@dataclass(frozen=True)
class RunRecord:
    """A run directory's ``config.json``: everything that fixed the run's result, and where it came from."""

    model: ModelRecord
    train: TrainConfig
    data: DataRecord
    split: RunSplit
    init: InitRecord
    optimizer: OptimizerRecord
    hardware: HardwareConfig
    seed: int
    git: GitRecord | None
    versions: dict[str, str | None]
    platform: str
    created_utc: str
    cv: CVRecord | None = None
    format: str = RUN_FORMAT
    version: int = RUN_VERSION


@dataclass(frozen=True)
class CheckpointMeta:
    """The ``"prinet"`` entry of a checkpoint: enough to rebuild its model without pickled classes.

    ``target_space`` is what the model regresses (``None`` in checkpoints written before target spaces: those
    regressed LiDAR-frame positions standardised with ``target_mean`` / ``target_std``).
    Shapes: target_mean, target_std (3,) metres, in the target space's coordinates.
    """

    model: str
    model_config: ModelConfig
    train_config: TrainConfig
    target_mean: tuple[float, float, float]
    target_std: tuple[float, float, float]
    pretrained_keys: tuple[str, ...]
    target_space: TargetSpace | None = None
    format: str = CHECKPOINT_FORMAT
    version: int = CHECKPOINT_VERSION


@dataclass(frozen=True)
class EvalResult:
    """One evaluation of a run's ``best.ckpt`` on a part of its stored split.

    ``metrics`` and ``baseline_train_mean`` are :func:`prinet.train.metrics.localization_metrics` results;
    ``baselines`` the geometric floor on the same samples (:func:`prinet.train.baselines.evaluate_baselines`),
    ``rmse_mean_vs_floor`` the model's mean RMSE over ``lidar_cluster``'s, ``no_points`` the samples left
    without a LiDAR point (their count, and the model's and the baselines' metrics on them), ``with_points`` the
    others (None when no sample is empty), ``uncertainty`` the calibration of the per-frame sigma (fractions of
    errors within 1 and 2 sigma per axis, all samples and per part), ``classification`` the class metrics of a
    run with a class head (:func:`prinet.train.evaluate.evaluate_classes`; None without one, and in files
    written before classification), ``typed_box`` where the run answers its empty views with their flight's box
    line (:mod:`prinet.train.typed_box`: how many, its lines and trust, and the network's own metrics on them);
    a cross-validation run adds every fold's ``folds``, their ``folds_summary`` and the ``selected_fold``.
    """

    run: str
    model: str
    checkpoint: str
    cache: str
    cache_hash: str | None
    split: str
    sequences: tuple[str, ...]
    noise: NoiseConfig
    metrics: dict[str, Any]
    baseline_train_mean: dict[str, Any]
    rmse_mean_vs_baseline: float
    baselines: dict[str, Any] | None = None
    rmse_mean_vs_floor: float | None = None
    no_points: dict[str, Any] | None = None
    with_points: dict[str, Any] | None = None
    uncertainty: dict[str, Any] | None = None
    classification: dict[str, Any] | None = None
    typed_box: dict[str, Any] | None = None
    folds: tuple[dict[str, Any], ...] | None = None
    folds_summary: dict[str, dict[str, Any]] | None = None
    selected_fold: int | None = None
    format: str = EVAL_FORMAT
    version: int = EVAL_VERSION


def _filled(config: object, old: dict[int, dict], versions: range) -> object:
    """``config`` (a dict) with each version's old settings where it lacks the key."""
    if isinstance(config, dict):
        for version in versions:
            config = {**old.get(version, {}), **config}
    return config


def upgrade(data: object, fmt: str, train_key: str, model_path: tuple[str, ...]) -> object:
    """Older data of format ``fmt`` as the current version: its training config (under ``train_key``) and model
    config (at ``model_path``, one or two keys deep) get the settings they were trained with (:data:`OLD_TRAIN`,
    :data:`OLD_MODEL`). Anything else is returned unchanged (and checked by the caller)."""
    if not (isinstance(data, dict) and data.get("format") == fmt and data.get("version") in OLD_TRAIN):
        return data
    versions = range(data["version"], max(OLD_TRAIN) + 1)
    out = {**data, "version": max(OLD_TRAIN) + 1}
    if train_key in out:
        out[train_key] = _filled(out[train_key], OLD_TRAIN, versions)
    key, *inner = model_path
    if inner and isinstance(out.get(key), dict) and inner[0] in out[key]:
        out[key] = {**out[key], inner[0]: _filled(out[key][inner[0]], OLD_MODEL, versions)}
    elif not inner and key in out:
        out[key] = _filled(out[key], OLD_MODEL, versions)
    return out


def record_from_dict(cls: type, data: object, fmt: str, version: int, source: str):
    """``cls`` from plain data: format and version first, then every key strictly (see the module docstring)."""
    check_format(data, fmt, version, source)
    try:
        return from_dict(cls, data, source)
    except ConfigError as exc:
        raise FormatError(str(exc)) from None


def read_run_record(run: str | Path) -> RunRecord:
    """The :class:`RunRecord` of run directory ``run``."""
    run = Path(run)
    if not (run / CONFIG).is_file():
        raise FormatError(f"{run}: not a prinet run directory (no {CONFIG}; train one with `prinet train`)")
    data = upgrade(read_json(run / CONFIG), RUN_FORMAT, "train", ("model", "config"))
    return record_from_dict(RunRecord, data, RUN_FORMAT, RUN_VERSION, str(run / CONFIG))


def write_run_record(run: str | Path, record: RunRecord) -> None:
    write_json(Path(run) / CONFIG, to_dict(record))


def checkpoint_meta(data: object, source: str | Path) -> CheckpointMeta:
    """The :class:`CheckpointMeta` of a loaded checkpoint's ``"prinet"`` entry (``source`` names the file)."""
    where = f"{source} (prinet metadata)"
    data = upgrade(data, CHECKPOINT_FORMAT, "train_config", ("model_config",))
    return record_from_dict(CheckpointMeta, data, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, where)


def read_eval(path: str | Path) -> EvalResult:
    """An :class:`EvalResult` written by :func:`write_eval`."""
    data = read_versioned_json(path, EVAL_FORMAT, EVAL_VERSION)
    return record_from_dict(EvalResult, data, EVAL_FORMAT, EVAL_VERSION, str(path))


def write_eval(path: str | Path, result: EvalResult) -> None:
    write_json(path, to_dict(result))


def with_cv(record: RunRecord, cv: CVRecord) -> RunRecord:
    """``record`` of the picked fold, as the cross-validation parent run's record."""
    return replace(record, cv=cv)


__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CONFIG",
    "EVAL_FORMAT",
    "EVAL_VERSION",
    "RUN_FORMAT",
    "RUN_VERSION",
    "CVRecord",
    "CheckpointMeta",
    "DataRecord",
    "EvalResult",
    "GitRecord",
    "GroupRecord",
    "InitRecord",
    "ModelRecord",
    "OptimizerRecord",
    "RunRecord",
    "Stage1Source",
    "checkpoint_meta",
    "read_eval",
    "read_run_record",
    "record_from_dict",
    "with_cv",
    "write_eval",
    "write_run_record",
]
