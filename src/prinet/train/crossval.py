"""K-fold cross-validation grouped by sequence on the training part of the 8:2 split (paper section V-A).

``fit_cv(out, request)`` trains fold ``i`` into ``out/folds/<i>`` (fold ``i`` validates, the other folds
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
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from prinet.models import ModelConfig
from prinet.storage import atomic_path, read_json, write_json
from prinet.train import run as rundir
from prinet.train.checkpoint import LAST
from prinet.train.config import DEFAULT_TRAIN, TrainConfig
from prinet.train.fit import RunRequest, fit_run
from prinet.train.hardware import check_hardware
from prinet.train.metrics import mean_std
from prinet.train.records import CVRecord, read_run_record, write_run_record
from prinet.train.stages import fit_stages

log = logging.getLogger(__name__)


def fold_source(source: str | Path, fold: int) -> Path:
    """A stage-1 source for fold ``fold``: the same fold of a CV run when it has one, else ``source``."""
    source = Path(source)
    per_fold = source / "folds" / str(fold)
    if (per_fold / "best.ckpt").is_file():
        return per_fold
    log.warning(
        "--init-from %s is not a CV run: fold %d starts from a model that may have trained on its "
        "validation sequences",
        source,
        fold,
    )
    return source


def train_cv(
    out: str | Path,
    cache: str | Path,
    model: str,
    model_config: ModelConfig | None = None,
    train: TrainConfig = DEFAULT_TRAIN,
    *,
    stages: bool = False,
    **options: Any,
) -> dict:
    """:func:`fit_cv` with a :class:`RunRequest` of these arguments (``options``: its other fields)."""
    return fit_cv(out, RunRequest(cache, model, model_config, train=train, **options), stages=stages)


@rundir.removes_unused_folder
def fit_cv(out: str | Path, request: RunRequest, stages: bool = False) -> dict:
    """Train all ``train.n_folds`` folds of ``request`` (optionally two-stage each) and pick the best fold.
    Finished folds keep their ``best.ckpt`` (a stage-2 fold starts from its stage-1 fold's) and lose ``last.ckpt``."""
    out, n_folds = Path(out), request.train.n_folds
    check_hardware(request.hardware)  # before the run folder is made
    zero = rundir.is_rank_zero()
    state = rundir.prepare_run_dir(out, request.resume, request.force, write=zero, rank_zero=zero)
    if state == "finished":
        return read_json(out / rundir.SUMMARY)
    folds = []
    for i in range(n_folds):
        sub = out / "folds" / str(i)
        if stages:
            folds.append(fit_stages(sub, replace(request, fold=i, init_from={}, resume=True, force=False)))
        else:
            init = {role: fold_source(src, i) for role, src in request.init_from.items()}
            folds.append(fit_run(sub, replace(request, fold=i, init_from=init, resume=True, force=False)))
    if (
        zero
    ):  # a finished fold is never resumed: its last.ckpt (3x best.ckpt with Adam's state) only takes disk
        for last in (out / "folds").rglob(LAST):
            if rundir.finished(last.parent):
                last.unlink()
    selected = int(np.argmin([f["best_val_loss"] for f in folds]))
    metric_keys = sorted(folds[selected]["best_val_metrics"])
    val_summary = {k: mean_std([f["best_val_metrics"][k] for f in folds]) for k in metric_keys}
    summary = {
        **folds[selected],
        "cv": True,
        "n_folds": n_folds,
        "selected_fold": selected,
        "folds": folds,
        "val_summary": val_summary,
    }
    if zero:
        src = out / "folds" / str(selected)
        with atomic_path(out / "best.ckpt") as tmp:
            try:  # one file for both names (92 MB at 224 px); every writer replaces a checkpoint, none edits one
                os.link(src / "best.ckpt", tmp)
            except OSError:  # a file system without hard links
                shutil.copyfile(src / "best.ckpt", tmp)
        write_json(out / rundir.NORMALISATION, read_json(src / rundir.NORMALISATION))
        fold_runs = tuple(str((out / "folds" / str(i)).resolve()) for i in range(n_folds))
        cv = CVRecord(n_folds, selected, stages, fold_runs, val_summary)
        write_run_record(out, replace(read_run_record(src), cv=cv))
        write_json(out / rundir.SUMMARY, summary)
    log.info(
        "%s: %d folds, val_rmse_mean_m %.4f ± %.4f; picked fold %d",
        out,
        n_folds,
        val_summary.get("val_rmse_mean_m", {}).get("mean", float("nan")),
        val_summary.get("val_rmse_mean_m", {}).get("std", float("nan")),
        selected,
    )
    return summary
