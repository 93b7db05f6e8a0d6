"""Two-stage training (paper section V-A): Image Only and Depth Only first, then the fusion model from their encoders.

``fit_stages(out, request)`` trains ``out/stage1/image_only`` and ``out/stage1/depth_only`` (reused when
finished, continued when killed), then the fusion model into ``out`` with ``init_from`` pointing at them:
the copied encoders fine-tune at ``lr_encoder``, everything new trains at ``lr_new`` (TrainConfig: 1e-4, 1e-3).
Which stage-1 runs a variant needs is what it declared at registration (:func:`prinet.models.variant`);
a single-modality variant has one stage and trains directly.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from prinet.models import STAGE1_ROLES, ModelConfig, variant
from prinet.preprocess.cache import Cache
from prinet.train import run as rundir
from prinet.train.config import DEFAULT_TRAIN, TrainConfig
from prinet.train.fit import RunRequest, fit_run, resolve_model_config
from prinet.train.hardware import check_hardware


def stage1_roles(model: str) -> tuple[str, ...]:
    """The stage-1 roles a fusion variant takes encoders from: ``("image", "depth")``, ``("image",)`` for the
    point-cloud variant, ``()`` for a single-modality variant (as registered)."""
    return variant(model).stage1


def train_stages(
    out: str | Path,
    cache: str | Path,
    model: str,
    model_config: ModelConfig | None = None,
    train: TrainConfig = DEFAULT_TRAIN,
    **options: Any,
) -> dict:
    """:func:`fit_stages` with a :class:`RunRequest` of these arguments (``options``: its other fields)."""
    return fit_stages(out, RunRequest(cache, model, model_config, train=train, **options))


@rundir.removes_unused_folder
def fit_stages(out: str | Path, request: RunRequest) -> dict:
    """Stage 1 (the needed single-modality runs under ``out/stage1/``), then ``request.model`` into ``out``."""
    out = Path(out)
    roles = stage1_roles(request.model)
    if not roles:
        return fit_run(out, request)
    check_hardware(request.hardware)  # before the run folder is made
    zero = rundir.is_rank_zero()
    state = rundir.prepare_run_dir(out, request.resume, request.force, write=zero, rank_zero=zero)
    if state == "finished":
        return fit_run(
            out, dataclasses.replace(request, train=fusion_train(request.train), resume=True, force=False)
        )
    model_config = resolve_model_config(Cache(request.cache), request.model_config, **request.model_overrides)
    init = {}
    for role in roles:
        sub = out / "stage1" / STAGE1_ROLES[role].variant
        fit_run(sub, stage1_request(request, role, model_config))
        init[role] = sub
    return fit_run(out, stage2_request(request, model_config, init, resume=state == "resume"))


def fusion_train(train: TrainConfig) -> TrainConfig:
    """The training config of stage 2: ``fusion_point_dropout``, ``fusion_occlusion`` and ``fusion_max_steps``
    replace ``point_dropout``, ``occlusion`` and ``max_steps``."""
    return dataclasses.replace(
        train,
        point_dropout=train.fusion_point_dropout,
        occlusion=train.fusion_occlusion,
        max_steps=train.fusion_max_steps,
    )


def stage1_request(request: RunRequest, role: str, model_config: ModelConfig) -> RunRequest:
    """The stage-1 run of ``role`` for fusion ``request`` (its single-modality variant, the same training
    config and hardware, ``model_config`` without the variant name), resumed or reused when it exists."""
    return dataclasses.replace(
        request,
        model=STAGE1_ROLES[role].variant,
        model_config=dataclasses.replace(model_config, variant=None),
        model_overrides={},
        init_from={},
        resume=True,
        force=False,
    )


def stage2_request(
    request: RunRequest, model_config: ModelConfig, init: dict[str, Path], resume: bool
) -> RunRequest:
    """The fusion run of ``request`` from the stage-1 runs ``init`` (``{role: run dir}``): its training config
    with the fusion run's point dropout and step budget (:func:`fusion_train`)."""
    return dataclasses.replace(
        request,
        train=fusion_train(request.train),
        model_config=model_config,
        model_overrides={},
        init_from=init,
        resume=resume,
        force=False,
    )
