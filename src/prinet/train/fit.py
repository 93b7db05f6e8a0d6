"""One training run, end to end: cache + model name + configs -> a run directory (see :mod:`prinet.train.run`).

``train_run`` checks its inputs before it writes anything (unknown model, empty cache, cache/model size or
channel mismatch, unreadable stage-1 checkpoints), fixes the split, the target normalisation and the
initial weights, writes ``config.json``, then fits with Lightning (early stopping on ``val_loss``,
:class:`~prinet.train.checkpoint.RunCheckpoint`, CSV log, progress bar) and writes ``summary.json``.

Under DDP every rank runs this function; only rank 0 writes (see :func:`prinet.train.run.is_rank_zero`), and
every rank derives the same split and initial weights from the same inputs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import EarlyStopping
from lightning.pytorch.loggers import CSVLogger

from prinet.config import from_dict, to_dict
from prinet.models import ModelConfig, describe_model, model_profile
from prinet.models.profiles import PROFILES
from prinet.preprocess.cache import Cache
from prinet.train import run as rundir
from prinet.train.checkpoint import LAST, RunCheckpoint, model_state, read_checkpoint
from prinet.train.config import DEFAULT_HARDWARE, DEFAULT_TRAIN, HardwareConfig, TrainConfig
from prinet.train.data import PARTS, CacheDataModule, RunSplit, plan_split, split_indices
from prinet.train.module import LocalizationModule, describe_groups, optimizer_groups
from prinet.train.targets import TargetSpace

log = logging.getLogger(__name__)

#: What each stage-1 role copies into a fusion model (``--init-from image=RUN depth=RUN``).
INIT_PREFIXES = {"image": ("image_encoder.", "image_head."), "depth": ("depth_encoder.", "depth_head.")}
#: The stage-1 variant that trains each role's encoder (``--stages auto``).
STAGE1_VARIANTS = {"image": "image_only", "depth": "depth_only"}


def cache_input_sizes(cache: Cache) -> dict:
    """The model-facing sizes a cache holds: ``crop_hw``, ``depth_hw`` and ``geo_channels``."""
    _, hc, wc = cache.fields["left"][0]
    c, hd, wd = cache.fields["geo"][0]
    return {"crop_hw": (int(hc), int(wc)), "depth_hw": (int(hd), int(wd)), "geo_channels": int(c)}


def resolve_model_config(cache: Cache, model_config: ModelConfig | None = None, profile: str | None = None,
                         **overrides: object) -> ModelConfig:  # fmt: skip
    """The model config for ``cache``: given, or the named profile, or the profile matching the cache's sizes.

    A config whose crop size, depth size or geometric channel count differs from the cache is an error.
    """
    sizes = cache_input_sizes(cache)
    if model_config is None:
        if profile is None:
            matching = [
                n
                for n, p in PROFILES.items()
                if p.crop_hw == sizes["crop_hw"] and p.depth_hw == sizes["depth_hw"]
            ]
            if not matching:
                raise ValueError(f"{cache.root}: no model profile has crops {sizes['crop_hw']} and depth "
                                 f"{sizes['depth_hw']}; pass --profile or a model config")  # fmt: skip
            profile = matching[0]
        model_config = model_profile(profile, **overrides)
    elif overrides:
        model_config = dataclasses.replace(model_config, **overrides)
    where = f"{cache.root}/manifest.json"
    if model_config.geo_channels != sizes["geo_channels"]:
        raise ValueError(f"{where}: the cache has {sizes['geo_channels']} geometric channels {list(cache.channels)}, "
                         f"the model expects {model_config.geo_channels} (ModelConfig.geo_channels)")  # fmt: skip
    for key in ("crop_hw", "depth_hw"):
        if tuple(getattr(model_config, key)) != sizes[key]:
            raise ValueError(f"{where}: the cache holds {key} {sizes[key]}, the model expects "
                             f"{tuple(getattr(model_config, key))} (ModelConfig.{key}; pick the matching --profile)")  # fmt: skip
    return model_config


def resolve_init_source(source: str | Path) -> Path:
    """A stage-1 source: a run directory (its ``best.ckpt``) or a checkpoint file."""
    source = Path(source)
    path = source / "best.ckpt" if source.is_dir() else source
    if not path.is_file():
        raise ValueError(
            f"--init-from {source}: no checkpoint (expected a run directory with best.ckpt, or a .ckpt)"
        )
    return path


def read_stage1(init_from: Mapping[str, str | Path]) -> dict[str, tuple[Path, dict]]:
    """Read each role's stage-1 checkpoint (before anything is written): ``{role: (path, checkpoint)}``."""
    out = {}
    for role, source in sorted(init_from.items()):
        if role not in INIT_PREFIXES:
            raise ValueError(f"--init-from {role}=...: unknown role (known: {', '.join(INIT_PREFIXES)})")
        path = resolve_init_source(source)
        out[role] = (path, read_checkpoint(path))
    return out


def copy_stage1(
    module: LocalizationModule, stage1: Mapping[str, tuple[Path, dict]]
) -> tuple[list[str], dict]:
    """Copy each role's encoder and head from its stage-1 checkpoint; returns (copied keys, record)."""
    keys: list[str] = []
    record = {}
    for role, (path, ckpt) in stage1.items():
        try:
            copied = module.model.load_submodules(model_state(ckpt), INIT_PREFIXES[role])
        except ValueError as exc:
            raise ValueError(f"--init-from {role}={path}: {exc}") from None
        src_mean = ckpt["state_dict"]["target_mean"]
        if not torch.allclose(src_mean, module.target_mean, rtol=1e-4, atol=1e-4):
            log.warning("--init-from %s: its target normalisation %s differs from this run's %s (another "
                        "split or cache?)", path, src_mean.tolist(), module.target_mean.tolist())  # fmt: skip
        keys += copied
        record[role] = {
            "checkpoint": str(path.resolve()),
            "model": ckpt["prinet"]["model"],
            "keys": len(copied),
        }
    return keys, record


# Lightning warnings that do not apply here: the CSV logger appends (it does not delete), the 2-core default of
# num_workers=0 is deliberate, tiny test runs have fewer batches than the logging interval.
_HARMLESS = ("Experiment logs directory", "isinstance\\(treespec, LeafSpec\\)", "The number of training batches",
             "does not have many workers")  # fmt: skip


def quiet_lightning_logs(debug: bool = False) -> None:
    """Lightning's device banners and tips at INFO hide our own lines: show its warnings only (unless debug)."""
    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.DEBUG if debug else logging.WARNING)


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


def _requested(
    model: str, model_config: ModelConfig | None, train: TrainConfig, cache: Cache, fold: int
) -> dict:
    return {"model": model, "model_config": None if model_config is None else to_dict(model_config),
            "train": to_dict(train), "data_hash": cache.manifest.get("config_hash"), "fold": fold}  # fmt: skip


def train_run(out: str | Path, cache: str | Path, model: str, model_config: ModelConfig | None = None,
              train: TrainConfig = DEFAULT_TRAIN, *, fold: int = 0, init_from: Mapping[str, str | Path] | None = None,
              hardware: HardwareConfig = DEFAULT_HARDWARE, resume: bool = False, force: bool = False,
              progress: bool = True, callbacks: Sequence[pl.Callback] = ()) -> dict:  # fmt: skip
    """Train ``model`` on ``cache`` into run directory ``out``; returns the run's ``summary.json`` content.

    ``resume``: continue from ``last.ckpt`` (a finished run is returned as is); ``force``: delete an existing
    run first. ``init_from``: ``{"image": RUN, "depth": RUN}`` stage-1 sources (two-stage training).
    """
    out = Path(out)
    describe_model(model)  # unknown name: ValueError listing the known ones
    cache_obj = Cache(cache)
    zero = rundir.is_rank_zero()
    requested = _requested(model, model_config, train, cache_obj, fold)
    # decide only; the folder is touched once every input below has been checked
    state = rundir.prepare_run_dir(out, resume, force, write=False, rank_zero=zero)
    if state == "finished":
        stored = rundir.read_run_config(out)
        rundir.check_resumable(_stored_view(stored), requested, out)
        log.info("%s: already finished; reusing it", out)
        return rundir.read_json(out / rundir.SUMMARY)
    if state == "resume":
        stored = rundir.read_run_config(out)
        rundir.check_resumable(_stored_view(stored), requested, out)
        read_checkpoint(out / LAST)  # a truncated or foreign last.ckpt: one clear error before Lightning
        model_config = from_dict(ModelConfig, stored["model"]["config"], str(out / rundir.CONFIG))
        model_config = dataclasses.replace(model_config, variant=None)
        split = RunSplit.from_dict(stored["split"])
        pretrained_keys = stored["init"]["copied_keys"]
    else:
        model_config = resolve_model_config(cache_obj, model_config)
        split = plan_split(cache_obj, train, fold)
        pretrained_keys = []
        stage1 = read_stage1(init_from or {})
    indices = {part: split_indices(cache_obj, split, part) for part in PARTS}
    for part in ("train", "val"):
        if len(indices[part]) == 0:
            raise ValueError(f"{cache_obj.root}: the {part} part of fold {fold} has no labelled samples")
    train_idx = indices["train"]
    space = TargetSpace.fit(train.target, cache_obj.target[train_idx], cache_obj.column("bbox")[train_idx],
                            cache_obj.rectified_left, cache_obj.rect_from_lidar)  # fmt: skip
    torch.manual_seed(train.seed)  # initial weights
    module = LocalizationModule(model, model_config, train, space, pretrained_keys)
    init_record: dict = {}
    if state == "fresh" and init_from:
        pretrained_keys, init_record = copy_stage1(module, stage1)
        module.pretrained_keys = tuple(pretrained_keys)
    groups = describe_groups(optimizer_groups(module.model, module.pretrained_keys, train))
    rundir.prepare_run_dir(out, resume, force, write=zero, rank_zero=zero)
    if zero and state == "fresh":
        config = {
            "format": rundir.RUN_FORMAT, "version": rundir.RUN_VERSION,
            "model": {"name": model, "config": to_dict(module.model.cfg),
                      "parameters": int(sum(p.numel() for p in module.model.parameters()))},
            "train": to_dict(train),
            "data": {"cache": str(Path(cache).resolve()), "cache_hash": cache_obj.manifest.get("config_hash"),
                     "channels": list(cache_obj.channels), "samples": len(cache_obj),
                     "counts": {p: int(len(indices[p])) for p in PARTS}},
            "split": split.to_dict(),
            "init": {"sources": init_record, "copied_keys": list(pretrained_keys)},
            "optimizer": {"name": "AdamW" if train.optimizer == "adamw" else "Adam",
                          "weight_decay": train.weight_decay, "schedule": train.schedule, "groups": groups},
            "hardware": to_dict(hardware), "seed": train.seed, **rundir.provenance(),
        }  # fmt: skip
        rundir.write_json(out / rundir.CONFIG, config)
        rundir.write_json(out / rundir.NORMALISATION, {"mean_m": list(space.mean), "std_m": list(space.std),
                                                       "samples": int(len(train_idx)),
                                                       "target_space": space.to_dict()})  # fmt: skip
    log.info("%s: training %s on %d samples (val %d, test %d); optimizer groups %s", out, model,
             len(indices["train"]), len(indices["val"]), len(indices["test"]), groups)  # fmt: skip
    data = CacheDataModule(cache_obj.root, indices, train.batch_size, train.num_workers, train.seed)
    data.cache = cache_obj
    stopper, saver = run_callbacks(train, out)
    trainer = pl.Trainer(
        accelerator=hardware.accelerator, devices=hardware.trainer_devices(), num_nodes=hardware.num_nodes,
        strategy=hardware.strategy, precision=hardware.precision, max_epochs=train.max_epochs,
        max_steps=train.max_steps, callbacks=[stopper, saver, *callbacks],
        logger=CSVLogger(out, name="", version=""), enable_checkpointing=False, enable_progress_bar=progress,
        enable_model_summary=False, num_sanity_val_steps=0, log_every_n_steps=train.log_every_n_steps,
        deterministic=train.deterministic, gradient_clip_val=train.gradient_clip_norm,
        use_distributed_sampler=False, default_root_dir=out,
    )  # fmt: skip
    t0 = time.perf_counter()
    with quiet_lightning():
        trainer.fit(
            module, datamodule=data, ckpt_path=out / LAST if state == "resume" else None, weights_only=True
        )
        if saver.best_epoch < 0:  # max_steps ended training before the first epoch-end validation
            trainer.validate(module, datamodule=data, verbose=False)
    summary = {
        "finished": True, "model": model, "fold": fold, "best_epoch": saver.best_epoch,
        "best_step": saver.best_step, "best_val_loss": saver.best_score, "best_val_metrics": saver.best_metrics,
        "epochs": trainer.current_epoch, "global_step": trainer.global_step,
        "stopped_early": bool(stopper.stopped_epoch), "wall_s": time.perf_counter() - t0, "resumed": state == "resume",
    }  # fmt: skip
    if trainer.is_global_zero:
        rundir.write_json(out / rundir.SUMMARY, summary)
    return summary


def _stored_view(stored: dict) -> dict:
    return {"model": stored["model"]["name"], "model_config": {**stored["model"]["config"], "variant": None},
            "train": stored["train"], "data_hash": stored["data"]["cache_hash"], "fold": stored["split"]["fold"]}  # fmt: skip
