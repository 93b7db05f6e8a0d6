"""Training and evaluation on PyTorch Lightning (paper sections IV-B3, IV-C, V-A); see docs/training.md.

- :func:`train_run`: one run (a model, a cache, a fold) into a run directory; :func:`train_stages`: the
  two-stage scheme (Image Only + Depth Only, then the fusion model from their encoders); :func:`train_cv`:
  every fold of the grouped cross-validation, picking the best.
- :func:`evaluate_run`: per-axis / 3D RMSE, error percentiles and range bins on the run's test sequences,
  optionally under test-time occlusion and LiDAR signal loss.
- :class:`TrainConfig`, :class:`HardwareConfig`: frozen configs (strict YAML via ``prinet.config``).
"""

from prinet.train.checkpoint import LoadedModel, load_model, read_checkpoint
from prinet.train.config import HardwareConfig, TrainConfig
from prinet.train.crossval import train_cv
from prinet.train.evaluate import evaluate_run
from prinet.train.fit import train_run
from prinet.train.stages import stage1_roles, train_stages

__all__ = [
    "HardwareConfig",
    "LoadedModel",
    "TrainConfig",
    "evaluate_run",
    "load_model",
    "read_checkpoint",
    "stage1_roles",
    "train_cv",
    "train_run",
    "train_stages",
]
