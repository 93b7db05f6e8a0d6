"""The run directory: what a training run writes, when it may write it, and where it came from.

::

    config.json          the RunRecord (prinet.train.records): model (name + ModelConfig), train (TrainConfig),
                         data (cache path + hash), split (sequence lists), init (stage-1 sources, copied
                         keys), optimizer groups, hardware, seed, git revision, package versions
    normalisation.json   mean / std of the training targets (metres, per axis)
    best.ckpt, last.ckpt Lightning checkpoints (+ "prinet" metadata), written atomically
    metrics.csv          Lightning's CSV log (per-step train losses, per-epoch validation metrics)
    summary.json         written when training ended: best epoch / val loss / val metrics, steps, wall time
    stage1/<variant>/    stage-1 runs of ``--stages auto``;  folds/<i>/  fold runs of ``--cv``

Nothing that exists is replaced unless the caller asked for ``resume`` (continue from ``last.ckpt``) or
``force`` (delete the artefacts above first, and only those).
"""

from __future__ import annotations

import functools
import logging
import os
import platform
import shutil
import subprocess
import time
from dataclasses import replace
from importlib import metadata
from pathlib import Path

from prinet.config import to_dict
from prinet.models.config import ModelConfig
from prinet.storage import read_json
from prinet.train.config import TrainConfig
from prinet.train.records import CONFIG, GitRecord, RunRecord

log = logging.getLogger(__name__)

NORMALISATION, SUMMARY, METRICS = "normalisation.json", "summary.json", "metrics.csv"
ARTEFACT_FILES = (
    CONFIG,
    NORMALISATION,
    SUMMARY,
    METRICS,
    "hparams.yaml",
    "best.ckpt",
    "last.ckpt",
    "cv.json",
    ".best.ckpt.tmp",
    ".last.ckpt.tmp",
)
ARTEFACT_DIRS = ("stage1", "folds", "eval")
PACKAGES = ("prinet", "torch", "torchvision", "lightning", "numpy", "opencv-contrib-python-headless")


def is_rank_zero() -> bool:
    """Whether this process is global rank 0 (before a Trainer exists: from the launcher's environment)."""
    if "RANK" in os.environ:
        return int(os.environ["RANK"]) == 0
    return int(os.environ.get("LOCAL_RANK", 0)) == 0 and int(os.environ.get("NODE_RANK", 0)) == 0


def existing_artefacts(run: Path) -> list[str]:
    return [n for n in (*ARTEFACT_FILES, *ARTEFACT_DIRS) if (run / n).exists()]


def finished(run: str | Path) -> bool:
    """Training of this run ended (``summary.json`` says so, and ``best.ckpt`` exists)."""
    run = Path(run)
    if not (run / SUMMARY).is_file() or not (run / "best.ckpt").is_file():
        return False
    try:
        return bool(read_json(run / SUMMARY).get("finished"))
    except ValueError:
        return False


def remove_artefacts(run: Path) -> None:
    """Delete what a run writes (files and stage/fold/eval folders above), nothing else."""
    for name in ARTEFACT_FILES:
        (run / name).unlink(missing_ok=True)
    for name in ARTEFACT_DIRS:
        if (run / name).is_dir():
            shutil.rmtree(run / name)


def prepare_run_dir(
    run: str | Path, resume: bool, force: bool, write: bool = True, rank_zero: bool = True
) -> str:
    """Decide what to do with ``run``: ``"fresh"``, ``"resume"`` (``last.ckpt`` exists) or ``"finished"``.

    An existing run is an error unless ``resume`` or ``force``; ``force`` removes its artefacts (only
    when ``write``: other ranks decide the same way without touching the disk). ``resume`` with no
    ``last.ckpt`` (killed before the first validation) starts fresh, unless a ``best.ckpt`` says that it
    trained (``last.ckpt`` was deleted): that is an error, not a silent restart over it. Other DDP ranks (``rank_zero`` false)
    start when rank 0 has already written this run's ``config.json``, so they do not treat it as a conflict.
    """
    run = Path(run)
    if run.exists() and not run.is_dir():
        raise ValueError(f"--out {run}: exists and is not a directory")
    found = existing_artefacts(run) if run.is_dir() else []
    blocking = [n for n in found if n not in ("stage1", "folds")]  # sub-runs are reused, not overwritten
    if force:
        if write and found:
            log.info("%s: --force: removing %s", run, ", ".join(found))
            remove_artefacts(run)
        state = "fresh"
    elif resume and finished(run):
        state = "finished"
    elif resume and (run / "last.ckpt").is_file():
        state = "resume"
    elif resume and (run / "best.ckpt").is_file() and not (run / "folds").is_dir():
        raise ValueError(
            f"--resume {run}: last.ckpt is missing but best.ckpt exists, so this run cannot be continued; "
            "--force deletes it and starts over"
        )
    elif resume:  # killed before its first checkpoint: nothing to continue
        if write and found:
            log.info(
                "%s: --resume: no checkpoint yet (stopped before the first validation); starting it", run
            )
        if write:
            for name in ARTEFACT_FILES:
                (run / name).unlink(missing_ok=True)
        state = "fresh"
    elif blocking and rank_zero:
        raise ValueError(
            f"--out {run}: already holds a training run ({', '.join(blocking)}); pass --resume "
            "to continue it or --force to delete it and start over"
        )
    else:
        state = "fresh"
    if write:
        run.mkdir(parents=True, exist_ok=True)
    return state


def removes_unused_folder(fit):
    """Decorator of a fit function taking ``out`` first: a run folder the call created is removed again when
    the call fails before any file was written in it (a bad fold count found by the first fold)."""

    @functools.wraps(fit)
    def wrapper(out, *args, **kwargs):
        existed = Path(out).exists()
        try:
            return fit(out, *args, **kwargs)
        except BaseException:
            if not existed and Path(out).is_dir() and not any(p.is_file() for p in Path(out).rglob("*")):
                shutil.rmtree(out)
            raise

    return wrapper


def git_revision() -> GitRecord | None:
    """Revision and dirtiness of the source tree prinet is imported from, or ``None`` outside git."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return GitRecord(rev, bool(status.strip()))


def package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def provenance() -> dict:
    """Where and with what a run was made: the provenance fields of :class:`RunRecord`."""
    return {
        "git": git_revision(),
        "versions": package_versions(),
        "platform": platform.platform(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def check_budget(stored: TrainConfig, asked: TrainConfig, summary: dict, run: Path) -> None:
    """Refuse to reuse a finished ``run`` as is when ``asked`` gives it more steps or epochs than the ones
    that ended it (early stopping did not): a finished run is not extended."""
    if summary.get("stopped_early"):
        return
    more = []
    if stored.max_steps != -1 and summary.get("global_step", 0) >= stored.max_steps:
        if asked.max_steps == -1 or asked.max_steps > stored.max_steps:
            more.append(f"--max-steps {asked.max_steps} (it ended at max_steps {stored.max_steps})")
    elif summary.get("epochs", 0) >= stored.max_epochs and asked.max_epochs > stored.max_epochs:
        more.append(f"--max-epochs {asked.max_epochs} (it ended at max_epochs {stored.max_epochs})")
    if more:
        raise ValueError(
            f"{run}: already finished; {more[0]} asks for more training, but a finished run is not extended: "
            "use --force to train it again with the new budget, or another --out"
        )


# Keys of TrainConfig a resumed run may change (they do not alter what was already trained).
RESUMABLE_CHANGES = ("max_epochs", "max_steps", "patience", "num_workers", "log_every_n_steps")


def check_resumable(
    stored: RunRecord,
    model: str,
    model_config: ModelConfig | None,
    train: TrainConfig,
    data_hash: str | None,
    fold: int,
    run: Path,
) -> None:
    """Refuse to resume ``run`` with a different model, data, split or training config than ``stored``.

    The model config is compared only when the caller gave one (``None``: the stored one is used).
    """
    diffs = []
    pairs = {
        "model": (stored.model.name, model),
        "data_hash": (stored.data.cache_hash, data_hash),
        "fold": (stored.split.fold, fold),
    }
    for key, (found, asked) in pairs.items():
        if found != asked:
            diffs.append(f"{key}: stored {found!r}, requested {asked!r}")
    if model_config is not None:
        cfg_s = to_dict(replace(stored.model.config, variant=None))
        cfg_r = to_dict(replace(model_config, variant=None))
        keys = [k for k in cfg_s if cfg_s[k] != cfg_r.get(k)]
        if keys:
            diffs.append(f"model config keys {keys}")
    train_s, train_r = to_dict(stored.train), to_dict(train)
    # freeze_copied acts only on what a run copied: a stage-1 run is the same run either way.
    free = RESUMABLE_CHANGES + (() if stored.init.copied_keys else ("freeze_copied",))
    keys = [k for k in train_s if k not in free and train_s[k] != train_r.get(k)]
    if keys:
        diffs.append(f"train config keys {keys}")
    if diffs:
        raise ValueError(
            f"{run}: cannot resume, the request differs from the stored run ({'; '.join(diffs)}); "
            "use the same options, or --force to start over"
        )
