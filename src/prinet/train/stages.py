"""Two-stage training (paper section V-A): Image Only and Depth Only first, then the fusion model from their encoders.

``train_stages(out, ...)`` trains ``out/stage1/image_only`` and ``out/stage1/depth_only`` (reused when
finished, continued when killed), then the fusion model into ``out`` with ``init_from`` pointing at them:
the copied encoders fine-tune at ``lr_encoder`` (1e-5), everything new trains at ``lr_new`` (1e-4).
A single-modality variant has one stage and trains directly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import lightning.pytorch as pl
import torch

from prinet.models import ModelConfig, build_model, model_profile
from prinet.preprocess.cache import Cache
from prinet.train import run as rundir
from prinet.train.config import DEFAULT_HARDWARE, DEFAULT_TRAIN, HardwareConfig, TrainConfig
from prinet.train.fit import INIT_PREFIXES, STAGE1_VARIANTS, resolve_model_config, train_run


def stage1_roles(model: str) -> tuple[str, ...]:
    """The stage-1 roles a fusion variant takes encoders from: ``("image", "depth")``, ``("image",)`` for the
    point-cloud variant, ``()`` for a single-modality variant."""
    with torch.device("meta"):  # structure only, no weights allocated
        keys = build_model(model, model_profile("quick")).state_dict().keys()
    has = {role: any(k.startswith(prefixes[0]) for k in keys) for role, prefixes in INIT_PREFIXES.items()}
    fusion = has["image"] and (has["depth"] or any(k.startswith("point_encoder.") for k in keys))
    return tuple(role for role in INIT_PREFIXES if has[role]) if fusion else ()


def train_stages(out: str | Path, cache: str | Path, model: str, model_config: ModelConfig | None = None,
                 train: TrainConfig = DEFAULT_TRAIN, *, fold: int = 0, hardware: HardwareConfig = DEFAULT_HARDWARE,
                 resume: bool = False, force: bool = False, progress: bool = True,
                 callbacks: Sequence[pl.Callback] = ()) -> dict:  # fmt: skip
    """Stage 1 (the needed single-modality runs under ``out/stage1/``), then ``model`` into ``out``."""
    out = Path(out)
    roles = stage1_roles(model)
    common = {"fold": fold, "hardware": hardware, "progress": progress, "callbacks": callbacks}
    if not roles:
        return train_run(out, cache, model, model_config, train, resume=resume, force=force, **common)
    zero = rundir.is_rank_zero()
    state = rundir.prepare_run_dir(out, resume, force, write=zero, rank_zero=zero)
    if state == "finished":
        return train_run(out, cache, model, model_config, train, resume=True, **common)
    model_config = resolve_model_config(Cache(cache), model_config)
    stage1_config = dataclasses.replace(model_config, variant=None)
    init = {}
    for role in roles:
        variant = STAGE1_VARIANTS[role]
        sub = out / "stage1" / variant
        train_run(sub, cache, variant, stage1_config, train, resume=True, **common)
        init[role] = sub
    return train_run(
        out, cache, model, model_config, train, init_from=init, resume=state == "resume", **common
    )
