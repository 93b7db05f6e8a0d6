"""One training run, end to end: a :class:`RunRequest` (cache, model name, configs) -> a run directory.

:func:`fit_run` (or :func:`train_run`, the same from plain arguments) checks its inputs before it writes
anything (unknown model, empty cache, cache/model size or channel mismatch, unreadable stage-1 checkpoints),
fixes the split, the target normalisation and the initial weights, writes ``config.json`` (a
:class:`~prinet.train.records.RunRecord`), then fits with Lightning (:mod:`prinet.train.trainer`: early
stopping on ``val_loss``, :class:`~prinet.train.checkpoint.RunCheckpoint`, CSV log, progress bar), fits what
is fitted after training into the best checkpoint (:func:`fit_after_training`) and writes ``summary.json``.

Under DDP every rank runs this function; only rank 0 writes (see :func:`prinet.train.run.is_rank_zero`), and
every rank derives the same split and initial weights from the same inputs.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch

from prinet.config import to_dict
from prinet.data.splits import PARTS
from prinet.fields import InputSizes
from prinet.models import STAGE1_ROLES, ModelConfig, variant
from prinet.models.network import LocalizationModel
from prinet.preprocess.cache import Cache
from prinet.storage import read_json, write_json
from prinet.train import run as rundir
from prinet.train.checkpoint import (
    BEST,
    LAST,
    load_model,
    model_state,
    read_checkpoint,
    read_meta,
    write_state,
)
from prinet.train.class_head import fit_class_head
from prinet.train.config import DEFAULT_HARDWARE, DEFAULT_TRAIN, HardwareConfig, TrainConfig
from prinet.train.crop_class import crop_stage
from prinet.train.data import (
    CacheDataModule,
    cache_classes,
    check_classes,
    part_indices,
    plan_split,
    training_indices,
)
from prinet.train.hardware import check_hardware, check_loader_workers
from prinet.train.module import LocalizationModule, describe_groups, optimizer_groups
from prinet.train.prior import (
    fit_box_prior,
    fit_depth_prior,
    fit_image_trust,
    fit_residual_trust,
)
from prinet.train.records import (
    DataRecord,
    GroupRecord,
    InitRecord,
    ModelRecord,
    OptimizerRecord,
    RunRecord,
    Stage1Source,
    read_run_record,
    write_run_record,
)
from prinet.train.targets import TargetSpace
from prinet.train.trainer import build_trainer, quiet_lightning, run_callbacks, sigterm_not_swallowed

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunRequest:
    """What to train, shared by :func:`fit_run`, :func:`fit_stages` and :func:`fit_cv` (one signature).

    - ``cache``: the cache folder; ``model``: a registered variant.
    - ``model_config``: the architecture (``None``: the defaults); its input sizes must be the cache's, which
      fill them when ``None``. ``model_overrides``: fields to change on it (``latent_dim``, ``pretrained``).
    - ``train``, ``hardware``: training and device configs; ``fold``: the validating fold of the split.
    - ``init_from``: ``{"image": RUN, "depth": RUN}`` stage-1 sources (two-stage training).
    - ``resume``: continue from ``last.ckpt`` (a finished run is returned as is); ``force``: delete an
      existing run first; ``progress``: the progress bar; ``callbacks``: extra Lightning callbacks.
    """

    cache: str | Path
    model: str
    model_config: ModelConfig | None = None
    model_overrides: Mapping[str, object] = field(default_factory=dict)
    train: TrainConfig = DEFAULT_TRAIN
    fold: int = 0
    init_from: Mapping[str, str | Path] = field(default_factory=dict)
    hardware: HardwareConfig = DEFAULT_HARDWARE
    resume: bool = False
    force: bool = False
    progress: bool = True
    callbacks: Sequence[pl.Callback] = ()

    @property
    def asks_model_config(self) -> bool:
        """Whether this request names a model config (else a resumed run keeps its stored one)."""
        return self.model_config is not None or bool(self.model_overrides)


def cache_input_sizes(cache: Cache) -> InputSizes:
    """The model-facing sizes a cache holds, read from its manifest's field shapes."""
    return InputSizes.from_shapes({name: shape for name, (shape, _) in cache.fields.items()})


def resolve_model_config(
    cache: Cache, model_config: ModelConfig | None = None, **overrides: object
) -> ModelConfig:
    """The model config for ``cache``: ``model_config`` (or the defaults) with ``overrides``, at the cache's sizes.

    A given config whose crop size, depth size or geometric channel count differs from the cache is an error;
    the padded point count is always the cache's.
    """
    sizes = cache_input_sizes(cache)
    if model_config is None:
        return dataclasses.replace(ModelConfig(), **overrides).at_sizes(sizes)
    model_config = dataclasses.replace(model_config, **overrides)
    where = f"{cache.root}/manifest.json"
    if model_config.geo_channels != sizes.geo_channels:
        raise ValueError(
            f"{where}: the cache has {sizes.geo_channels} geometric channels {list(cache.channels)}, "
            f"the model expects {model_config.geo_channels} (ModelConfig.geo_channels)"
        )
    for key in ("crop_hw", "depth_hw"):
        if tuple(getattr(model_config, key)) != getattr(sizes, key):
            raise ValueError(
                f"{where}: the cache holds {key} {getattr(sizes, key)}, the model expects "
                f"{tuple(getattr(model_config, key))} (ModelConfig.{key}; pick the matching --profile)"
            )
    return model_config.at_sizes(sizes)


def with_classes(model_config: ModelConfig, cache: Cache, train: TrainConfig) -> ModelConfig:
    """``model_config`` with its class head's classes (``ModelConfig.classes``): the cache's labelled class ids
    where ``train.class_steps`` > 0 and the config names none, none where it is 0 (an untrained head would
    answer at random). A config that names classes must know every class the cache's labels hold."""
    if train.class_steps == 0:
        return dataclasses.replace(model_config, classes=())
    if model_config.classes:
        check_classes(model_config.classes, cache, "the asked model config")
        return model_config
    found = cache_classes(cache)
    if not found:
        log.warning("%s: no class labels; the run gets no class head (TrainConfig.class_steps)", cache.root)
    return dataclasses.replace(model_config, classes=found)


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
        if role not in STAGE1_ROLES:
            raise ValueError(f"--init-from {role}=...: unknown role (known: {', '.join(STAGE1_ROLES)})")
        path = resolve_init_source(source)
        out[role] = (path, read_checkpoint(path))
    return out


def copy_stage1(
    module: LocalizationModule, stage1: Mapping[str, tuple[Path, dict]]
) -> tuple[list[str], dict[str, Stage1Source]]:
    """Copy each role's encoder and head from its stage-1 checkpoint; returns (copied keys, sources)."""
    keys: list[str] = []
    record = {}
    for role, (path, ckpt) in stage1.items():
        try:
            copied = module.model.load_stage1(role, model_state(ckpt))
        except ValueError as exc:
            raise ValueError(f"--init-from {role}={path}: {exc}") from None
        src_mean = ckpt["state_dict"]["target_mean"]
        if not torch.allclose(src_mean, module.target_mean, rtol=1e-4, atol=1e-4):
            log.warning(
                "--init-from %s: its target normalisation %s differs from this run's %s (another "
                "split or cache?)",
                path,
                src_mean.tolist(),
                module.target_mean.tolist(),
            )
        keys += copied
        record[role] = Stage1Source(str(path.resolve()), read_meta(ckpt, path).model, len(copied))
    return keys, record


def train_run(
    out: str | Path,
    cache: str | Path,
    model: str,
    model_config: ModelConfig | None = None,
    train: TrainConfig = DEFAULT_TRAIN,
    **options: Any,
) -> dict:
    """Train ``model`` on ``cache`` into run directory ``out``: :func:`fit_run` with a :class:`RunRequest`
    of these arguments (``options``: its other fields); returns the run's ``summary.json`` content."""
    return fit_run(out, RunRequest(cache, model, model_config, train=train, **options))


def fit_run(out: str | Path, request: RunRequest) -> dict:
    """Train ``request`` into run directory ``out``; returns the run's ``summary.json`` content."""
    out, req, train, hardware = Path(out), request, request.train, request.hardware
    variant(req.model)  # unknown name: ValueError listing the known ones
    check_hardware(hardware)  # before Lightning could start a process per device
    check_loader_workers(train.num_workers)
    cache_obj = Cache(req.cache)
    zero = rundir.is_rank_zero()
    data_hash = cache_obj.manifest.get("config_hash")
    # decide only; the folder is touched once every input below has been checked
    state = rundir.prepare_run_dir(out, req.resume, req.force, write=False, rank_zero=zero)
    if state in ("finished", "resume"):
        stored = read_run_record(out)
        asked = (
            with_classes(
                resolve_model_config(cache_obj, req.model_config, **req.model_overrides), cache_obj, train
            )
            if req.asks_model_config
            else None
        )
        rundir.check_resumable(stored, req.model, asked, train, data_hash, req.fold, out)
        if state == "finished":
            summary = read_json(out / rundir.SUMMARY)
            rundir.check_budget(stored.train, train, summary, out)
            log.info("%s: already finished; reusing it", out)
            return summary
        read_checkpoint(out / LAST)  # a truncated or foreign last.ckpt: one clear error before Lightning
        model_config = dataclasses.replace(stored.model.config, variant=None)
        split = stored.split
        pretrained_keys = list(stored.init.copied_keys)
    else:
        model_config = resolve_model_config(cache_obj, req.model_config, **req.model_overrides)
        model_config = with_classes(model_config, cache_obj, train)
        split = plan_split(cache_obj, train.split, req.fold)
        pretrained_keys = []
        stage1 = read_stage1(req.init_from)
    empty_views = variant(req.model).reads_image if train.empty_views is None else train.empty_views
    indices = training_indices(cache_obj, split, empty_views)
    for part in ("train", "val"):
        if len(indices[part]) == 0:
            raise ValueError(f"{cache_obj.root}: the {part} part of fold {req.fold} has no labelled samples")
    train_idx = indices["train"]
    # The standardisation is the split's, over every training sample whichever a model trains on (empty views
    # or not), so that a stage-1 head copied into stage 2 answers in the fusion's units.
    space_idx = part_indices(cache_obj, split, "train")
    space = TargetSpace.fit(
        train.target,
        cache_obj.target[space_idx],
        cache_obj.column("bbox")[space_idx],
        cache_obj.rectified_left,
        cache_obj.rect_from_lidar,
    )
    torch.manual_seed(train.seed)  # initial weights
    module = LocalizationModule(req.model, model_config, train, space, pretrained_keys)
    sources: dict[str, Stage1Source] = {}
    if state == "fresh" and "depth" not in req.init_from:  # a copied depth branch brings its own prior
        fit_depth_prior(module.model, cache_obj, train_idx, space)
    if state == "fresh" and "image" not in req.init_from:  # so does a copied image branch
        fit_box_prior(module.model, cache_obj, train_idx, space)
    if state == "fresh" and req.init_from:
        pretrained_keys, sources = copy_stage1(module, stage1)
        module.pretrained_keys = tuple(pretrained_keys)
    groups = describe_groups(optimizer_groups(module.model, module.pretrained_keys, train))
    stopper, saver = run_callbacks(train, out)
    trainer = build_trainer(out, train, hardware, [stopper, saver, *req.callbacks], req.progress)
    rundir.prepare_run_dir(out, req.resume, req.force, write=zero, rank_zero=zero)
    if zero and state == "fresh":
        record = RunRecord(
            model=ModelRecord(
                req.model, module.model.cfg, int(sum(p.numel() for p in module.model.parameters()))
            ),
            train=train,
            data=DataRecord(
                str(Path(req.cache).resolve()),
                data_hash,
                tuple(cache_obj.channels),
                len(cache_obj),
                {p: int(len(indices[p])) for p in PARTS},
            ),
            split=split,
            init=InitRecord(sources, tuple(pretrained_keys)),
            optimizer=OptimizerRecord(
                "AdamW" if train.optimizer == "adamw" else "Adam",
                train.weight_decay,
                {k: GroupRecord(**g) for k, g in groups.items()},
                train.schedule,
            ),
            hardware=hardware,
            seed=train.seed,
            **rundir.provenance(),
        )
        write_run_record(out, record)
        write_json(
            out / rundir.NORMALISATION,
            {
                "mean_m": list(space.mean),
                "std_m": list(space.std),
                "samples": int(len(space_idx)),
                "target_space": to_dict(space),
            },
        )
    log.info(
        "%s: training %s on %d samples (val %d, test %d); optimizer groups %s",
        out,
        req.model,
        len(indices["train"]),
        len(indices["val"]),
        len(indices["test"]),
        groups,
    )
    data = CacheDataModule(
        cache_obj.root,
        indices,
        train.batch_size,
        train.num_workers,
        train.seed,
        point_dropout=train.point_dropout,
        occlusion=train.occlusion,
    )
    data.cache = cache_obj
    t0 = time.perf_counter()
    with quiet_lightning(), sigterm_not_swallowed(trainer):
        trainer.fit(
            module, datamodule=data, ckpt_path=out / LAST if state == "resume" else None, weights_only=True
        )
        if saver.best_epoch < 0:  # max_steps ended training before the first epoch-end validation
            trainer.validate(module, datamodule=data, verbose=False)
    if trainer.is_global_zero:
        trust, residual_trust, class_fit = fit_after_training(
            module.model, out / BEST, cache_obj, indices, space, train, copied_image="image" in req.init_from
        )
        prior = getattr(getattr(module.model, "image_head", None), "prior", None)
        if trust is None and prior is not None:  # a copied image branch: the trust it brought
            trust = [float(t) for t in prior.trust]
        crop_fit = None
        if variant(req.model).reads_image:  # the crop classifier of a model that reads the crops
            classes, source = module.model.cfg.classes, req.init_from.get("image")
            crop_fit = crop_stage(out, cache_obj, indices, classes, train.crop_epochs, train.seed, source)
    else:
        trust = residual_trust = class_fit = crop_fit = None
    summary = {
        "finished": True,
        "model": req.model,
        "fold": req.fold,
        "best_epoch": saver.best_epoch,
        "best_step": saver.best_step,
        "best_val_loss": saver.best_score,
        "best_val_metrics": saver.best_metrics,
        "epochs": trainer.current_epoch,
        "global_step": trainer.global_step,
        "stopped_early": bool(stopper.stopped_epoch),
        "wall_s": time.perf_counter() - t0,
        "resumed": state == "resume",
        "image_trust": trust,
        "residual_trust": residual_trust,
        "class_head": class_fit,
        "crop_classifier": crop_fit,
    }
    if trainer.is_global_zero:
        write_json(out / rundir.SUMMARY, summary)
    return summary


def fit_after_training(
    model: LocalizationModel,
    best_path: Path,
    cache: Cache,
    indices: Mapping[str, np.ndarray],
    space: TargetSpace,
    train: TrainConfig,
    copied_image: bool,
) -> tuple[list[float] | None, list[float] | None, dict | None]:
    """The fits over a run's best checkpoint once training has ended, written back into it: the image head's
    trust (on every validation sample, where the run trained its own image branch; a copied one brought its
    own), PRI-Net's switch's residual trust (on every validation sample, its depth view emptied), and the class
    head (its own stage over the frozen network). Returns the image trust, the residual trust and the class
    head's summary, each ``None`` where the model has none."""
    trusts = getattr(getattr(model, "image_head", None), "prior", None) is not None and not copied_image
    switch = getattr(model, "fallback", False)
    trust = residual_trust = class_fit = None
    if not (trusts or switch or model.class_head is not None):
        return trust, residual_trust, class_fit
    best, fitted = load_model(best_path).model, []
    if trusts and len(indices["val"]):
        trust = fit_image_trust(best, cache, indices["val"], space)
        fitted += ["image_head.prior.trust"]
    if switch and len(indices["val"]):
        residual_trust = fit_residual_trust(best, cache, indices["val"], space)
        fitted += ["regressor.trust"]
    if best.class_head is not None:
        class_fit = fit_class_head(
            best, cache, indices["train"], indices["val"], train.class_steps, train.seed
        )
        fitted += [f"class_head.{k}" for k in best.class_head.state_dict()]
    if fitted:
        write_state(best_path, best, tuple(fitted))
    return trust, residual_trust, class_fit
