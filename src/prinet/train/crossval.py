"""K-fold cross-validation grouped by sequence on the training part of the 8:2 split (paper section V-A).

``train_cv(out, ...)`` trains fold ``i`` into ``out/folds/<i>`` (fold ``i`` validates, the other folds
train; the test sequences are the same for every fold), reports mean ± std (sample std) of the folds'
best validation metrics, and **picks** the fold with the lowest best ``val_loss``: its ``best.ckpt`` and
normalisation become the parent run's, so ``out`` is an ordinary run directory (evaluate, export) whose
``config.json`` also lists the folds. ``prinet evaluate`` on it reports the picked model's test metrics and
every fold's (mean ± std). Folds are reused when finished and continued when killed.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

import lightning.pytorch as pl
import numpy as np

from prinet.models import ModelConfig
from prinet.train import run as rundir
from prinet.train.config import DEFAULT_HARDWARE, DEFAULT_TRAIN, HardwareConfig, TrainConfig
from prinet.train.fit import train_run
from prinet.train.metrics import mean_std
from prinet.train.stages import train_stages

log = logging.getLogger(__name__)


def fold_source(source: str | Path, fold: int) -> Path:
    """A stage-1 source for fold ``fold``: the same fold of a CV run when it has one, else ``source``."""
    source = Path(source)
    per_fold = source / "folds" / str(fold)
    if (per_fold / "best.ckpt").is_file():
        return per_fold
    log.warning("--init-from %s is not a CV run: fold %d starts from a model that may have trained on its "
                "validation sequences", source, fold)  # fmt: skip
    return source


def train_cv(out: str | Path, cache: str | Path, model: str, model_config: ModelConfig | None = None,
             train: TrainConfig = DEFAULT_TRAIN, *, stages: bool = False,
             init_from: Mapping[str, str | Path] | None = None, hardware: HardwareConfig = DEFAULT_HARDWARE,
             resume: bool = False, force: bool = False, progress: bool = True,
             callbacks: Sequence[pl.Callback] = ()) -> dict:  # fmt: skip
    """Train all ``train.n_folds`` folds of ``model`` (optionally two-stage each) and pick the best fold."""
    out = Path(out)
    zero = rundir.is_rank_zero()
    state = rundir.prepare_run_dir(out, resume, force, write=zero, rank_zero=zero)
    if state == "finished":
        return rundir.read_json(out / rundir.SUMMARY)
    common = {"hardware": hardware, "progress": progress, "callbacks": callbacks, "resume": True}
    folds = []
    for i in range(train.n_folds):
        sub = out / "folds" / str(i)
        if stages:
            folds.append(train_stages(sub, cache, model, model_config, train, fold=i, **common))
        else:
            init = {role: fold_source(src, i) for role, src in (init_from or {}).items()}
            folds.append(train_run(sub, cache, model, model_config, train, fold=i, init_from=init, **common))
    selected = int(np.argmin([f["best_val_loss"] for f in folds]))
    metric_keys = sorted(folds[selected]["best_val_metrics"])
    val_summary = {k: mean_std([f["best_val_metrics"][k] for f in folds]) for k in metric_keys}
    summary = {**folds[selected], "cv": True, "n_folds": train.n_folds, "selected_fold": selected,
               "folds": folds, "val_summary": val_summary}  # fmt: skip
    if zero:
        src = out / "folds" / str(selected)
        tmp = out / ".best.ckpt.tmp"
        shutil.copyfile(src / "best.ckpt", tmp)
        os.replace(tmp, out / "best.ckpt")
        rundir.write_json(out / rundir.NORMALISATION, rundir.read_json(src / rundir.NORMALISATION))
        config = rundir.read_run_config(src)
        config["cv"] = {"n_folds": train.n_folds, "selected": selected, "stages": stages,
                        "fold_runs": [str((out / "folds" / str(i)).resolve()) for i in range(train.n_folds)],
                        "val_summary": val_summary}  # fmt: skip
        rundir.write_json(out / rundir.CONFIG, config)
        rundir.write_json(out / rundir.SUMMARY, summary)
    log.info("%s: %d folds, val_rmse_mean_m %.4f ± %.4f; picked fold %d", out, train.n_folds,
             val_summary.get("val_rmse_mean_m", {}).get("mean", float("nan")),
             val_summary.get("val_rmse_mean_m", {}).get("std", float("nan")), selected)  # fmt: skip
    return summary
