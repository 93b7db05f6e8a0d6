"""Named model variants: ``build_model(name, cfg)``, ``list_models()``, and the ``register`` decorator.

Each builder takes a :class:`ModelConfig` and returns a :class:`LocalizationModel`; its docstring's
first line is the variant's one-line description (``describe_model``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from prinet.models.network import DepthOnly, ImageOnly, LocalizationModel, PRINet, SimpleConcat
from prinet.models.profiles import ModelConfig

Builder = Callable[[ModelConfig], LocalizationModel]
_REGISTRY: dict[str, Builder] = {}


def register(name: str) -> Callable[[Builder], Builder]:
    """Decorator adding a builder under ``name``; a name can be registered once."""

    def add(builder: Builder) -> Builder:
        if name in _REGISTRY:
            raise ValueError(f"register: model {name!r} is already registered")
        _REGISTRY[name] = builder
        return builder

    return add


def list_models() -> list[str]:
    """Registered variant names, sorted."""
    return sorted(_REGISTRY)


def describe_model(name: str) -> str:
    """The one-line description of variant ``name``."""
    doc = _builder(name).__doc__ or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def build_model(name: str, cfg: ModelConfig | None = None) -> LocalizationModel:
    """Build variant ``name`` from ``cfg`` (default: the paper profile); ``model.cfg.variant`` records ``name``."""
    builder = _builder(name)
    cfg = cfg or ModelConfig()
    if cfg.variant is not None and cfg.variant != name:
        raise ValueError(f"build_model: name {name!r} disagrees with ModelConfig.variant {cfg.variant!r}")
    return builder(dataclasses.replace(cfg, variant=name))


def _builder(name: str) -> Builder:
    if name not in _REGISTRY:
        raise ValueError(f"unknown model {name!r} (known: {', '.join(list_models())})")
    return _REGISTRY[name]


@register("prinet")
def prinet(cfg: ModelConfig) -> LocalizationModel:
    """PRI-Net: stereo crops + box, 3DPCS depth, RAF fusion, variational IB, residual regression (Table I)."""
    return PRINet(cfg, depth_input="geo", bottleneck="vib")


@register("prinet_mlp")
def prinet_mlp(cfg: ModelConfig) -> LocalizationModel:
    """PRI-Net with the deterministic MLP bottleneck (Table II "MLP")."""
    return PRINet(cfg, depth_input="geo", bottleneck="mlp")


@register("prinet_pointnet")
def prinet_pointnet(cfg: ModelConfig) -> LocalizationModel:
    """Point-cloud baseline (section V-C): PointNet on the ROI-frustum points replaces 3DPCS + depth encoder."""
    return PRINet(cfg, depth_input="points", bottleneck="vib")


@register("image_only")
def image_only(cfg: ModelConfig) -> LocalizationModel:
    """Image Only, ROI crops + box vector (the best input strategy of section V-B)."""
    return ImageOnly(cfg, strategy="roi_bbox")


@register("image_only_roi")
def image_only_roi(cfg: ModelConfig) -> LocalizationModel:
    """Image Only, ROI crops without the box vector."""
    return ImageOnly(cfg, strategy="roi")


@register("image_only_masked_full")
def image_only_masked_full(cfg: ModelConfig) -> LocalizationModel:
    """Image Only, masked full left image (one view, no box vector)."""
    return ImageOnly(cfg, strategy="masked_full")


@register("depth_only")
def depth_only(cfg: ModelConfig) -> LocalizationModel:
    """Depth Only: geometric tensor -> depth encoder -> depth head."""
    return DepthOnly(cfg)


@register("simple_concat")
def simple_concat(cfg: ModelConfig) -> LocalizationModel:
    """Simple Concat: [x^c; x^l] regressed directly (no gating, no residual, no bottleneck)."""
    return SimpleConcat(cfg)
