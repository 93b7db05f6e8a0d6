"""The Lightning side of a run: the Trainer from a run's configs, its callbacks, and its noise kept down.

:func:`build_trainer` is called before a run's folder is touched, so that a request Lightning refuses is one
error with nothing written; :func:`sigterm_not_swallowed` makes a SIGTERM stop a run as an interruption (exit
143), never as success.
"""

from __future__ import annotations

import contextlib
import logging
import warnings
from pathlib import Path

import lightning.pytorch as pl
from lightning.pytorch.callbacks import EarlyStopping
from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.utilities.exceptions import MisconfigurationException, SIGTERMException

from prinet.interrupt import Interrupted
from prinet.train.checkpoint import RunCheckpoint
from prinet.train.config import HardwareConfig, TrainConfig

# Lightning warnings that do not apply here: the CSV logger appends (it does not delete), the 2-core default of
# num_workers=0 is deliberate, tiny test runs have fewer batches than the logging interval.
_HARMLESS = (
    "Experiment logs directory",
    "isinstance\\(treespec, LeafSpec\\)",
    "The number of training batches",
    "does not have many workers",
)


def quiet_lightning_logs(debug: bool = False) -> None:
    """Lightning's device banners and tips at INFO hide our own lines: show its warnings only (unless debug)."""
    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.DEBUG if debug else logging.WARNING)


@contextlib.contextmanager
def sigterm_not_swallowed(trainer: pl.Trainer):
    """A SIGTERM that Lightning noted but turned into its ``SIGTERMException`` (a ``SystemExit`` with code 0),
    as it does when the signal lands while its own handler runs before ours, stops the run as
    :class:`~prinet.interrupt.Interrupted` (exit 143, the one line), never as success."""
    import signal

    try:
        yield
    except SIGTERMException:
        raise Interrupted(signal.SIGTERM) from None
    if trainer.received_sigterm:
        raise Interrupted(signal.SIGTERM)


@contextlib.contextmanager
def quiet_lightning():
    """Silence the harmless Lightning warnings above for the duration of a fit."""
    with warnings.catch_warnings():
        for message in _HARMLESS:
            warnings.filterwarnings("ignore", message=f".*{message}")
        yield


def run_callbacks(train: TrainConfig, out: str | Path) -> tuple[EarlyStopping, RunCheckpoint]:
    """Early stopping on ``val_loss`` (``patience`` epochs without a ``min_delta`` improvement) and the
    checkpoint writer; early stopping comes first so the checkpoint holds its updated state."""
    stopper = EarlyStopping(
        monitor="val_loss",
        patience=train.patience,
        min_delta=train.min_delta,
        mode="min",
        check_on_train_epoch_end=False,
    )  # at validation end, like the checkpoint (resume-safe)
    return stopper, RunCheckpoint(out)


def build_trainer(
    out: Path, train: TrainConfig, hardware: HardwareConfig, callbacks: list, progress: bool
) -> pl.Trainer:
    """The Lightning Trainer of a run, built before the run directory is touched: a request Lightning refuses
    (a strategy that needs a GPU, a precision the machine lacks) is one error and nothing is written."""
    try:
        return pl.Trainer(
            accelerator=hardware.accelerator,
            devices=hardware.trainer_devices(),
            num_nodes=hardware.num_nodes,
            strategy=hardware.strategy,
            precision=hardware.precision,
            max_epochs=train.max_epochs,
            max_steps=train.max_steps,
            callbacks=callbacks,
            logger=CSVLogger(out, name="", version=""),
            enable_checkpointing=False,
            enable_progress_bar=progress,
            enable_model_summary=False,
            num_sanity_val_steps=0,
            log_every_n_steps=train.log_every_n_steps,
            deterministic=train.deterministic,
            gradient_clip_val=train.gradient_clip_norm,
            use_distributed_sampler=False,
            default_root_dir=out,
        )
    except (ValueError, TypeError, ImportError, MisconfigurationException) as exc:
        options = (
            f"--accelerator {hardware.accelerator} --devices {hardware.devices} --strategy {hardware.strategy} "
            f"--precision {hardware.precision}"
        )
        raise ValueError(f"{options}: Lightning refuses them ({str(exc).splitlines()[0]})") from None


__all__ = [
    "build_trainer",
    "quiet_lightning",
    "quiet_lightning_logs",
    "run_callbacks",
    "sigterm_not_swallowed",
]
