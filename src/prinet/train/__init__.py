"""Training and evaluation on PyTorch Lightning (paper sections IV-B3, IV-C, V-A); see docs/training.md.

- :class:`RunRequest`: what to train (cache, model, configs, fold, stage-1 sources, resume/force).
- :func:`fit_run`: one run into a run directory; :func:`fit_stages`: the two-stage scheme (Image Only +
  Depth Only, then the fusion model from their encoders); :func:`fit_cv`: every fold of the grouped
  cross-validation, picking the best. :func:`train_run`, :func:`train_stages`, :func:`train_cv` do the same
  from plain arguments.
- :func:`evaluate_run`: per-axis / 3D RMSE, error percentiles and range bins on the run's test sequences,
  optionally under test-time occlusion and LiDAR signal loss.
- :mod:`prinet.train.records`: the typed records a run leaves (``config.json``, checkpoint metadata,
  evaluation results), read strictly.
- :class:`TrainConfig`, :class:`HardwareConfig`: frozen configs (strict YAML via ``prinet.config``).
"""

from prinet.train.checkpoint import LoadedModel, load_model, read_checkpoint, read_meta
from prinet.train.config import HardwareConfig, TrainConfig
from prinet.train.crossval import fit_cv, train_cv
from prinet.train.evaluate import evaluate_run
from prinet.train.fit import RunRequest, fit_run, train_run
from prinet.train.records import (
    CheckpointMeta,
    EvalResult,
    RunRecord,
    read_eval,
    read_run_record,
    write_eval,
)
from prinet.train.stages import fit_stages, stage1_roles, train_stages

__all__ = [
    "CheckpointMeta",
    "EvalResult",
    "HardwareConfig",
    "LoadedModel",
    "RunRecord",
    "RunRequest",
    "TrainConfig",
    "evaluate_run",
    "fit_cv",
    "fit_run",
    "fit_stages",
    "load_model",
    "read_checkpoint",
    "read_eval",
    "read_meta",
    "read_run_record",
    "stage1_roles",
    "train_cv",
    "train_run",
    "train_stages",
    "write_eval",
]
