"""Named model variants: ``build_model(name, cfg)``, ``list_models()``, and the ``register`` decorator.

Each builder takes a :class:`ModelConfig` and returns a :class:`LocalizationModel`; its docstring's
first line is the variant's one-line description (``describe_model``). The registration also declares what
training needs to know about the variant (:class:`Variant`), so adding one never means editing ``train/``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

from prinet.models.baselines import DepthOnly, ImageOnly, SimpleConcat
from prinet.models.config import TABLE_I, ModelConfig
from prinet.models.network import AUXILIARY_LOSSES, STAGE1_ROLES, LocalizationModel, PRINet

Builder = Callable[[ModelConfig], LocalizationModel]


@dataclass(frozen=True)
class Variant:
    """A registered variant: its builder and what training needs to know about it.

    - ``stage1``: the stage-1 roles (keys of ``STAGE1_ROLES``) whose single-modality runs it takes its
      encoders from in two-stage training; ``()`` trains in one stage.
    - ``auxiliary_losses``: the branch estimates (of ``AUXILIARY_LOSSES``) that get their own term of
      eq. (12) because they are heads separate from the output.
    - ``reads_image``: whether it reads an image: it then has an image estimate y^c (the wire's ``y_img``, so
      it can be deployed) and trains on the samples with an empty depth view (``TrainConfig.empty_views``).
    """

    name: str
    builder: Builder
    stage1: tuple[str, ...] = ()
    auxiliary_losses: tuple[str, ...] = ()
    reads_image: bool = True


_REGISTRY: dict[str, Variant] = {}


def register(
    name: str,
    *,
    stage1: tuple[str, ...] = (),
    auxiliary_losses: tuple[str, ...] = (),
    reads_image: bool = True,
) -> Callable[[Builder], Builder]:
    """Decorator adding a builder under ``name`` with its declarations; a name can be registered once."""
    unknown = [r for r in stage1 if r not in STAGE1_ROLES] + [
        a for a in auxiliary_losses if a not in AUXILIARY_LOSSES
    ]
    if unknown:
        raise ValueError(
            f"register {name!r}: unknown stage-1 role or auxiliary loss {unknown[0]!r} "
            f"(roles: {list(STAGE1_ROLES)}, losses: {list(AUXILIARY_LOSSES)})"
        )

    def add(builder: Builder) -> Builder:
        if name in _REGISTRY:
            raise ValueError(f"register: model {name!r} is already registered")
        _REGISTRY[name] = Variant(name, builder, tuple(stage1), tuple(auxiliary_losses), reads_image)
        return builder

    return add


def variant(name: str) -> Variant:
    """The registration of variant ``name`` (an unknown name lists the known ones)."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown model {name!r} (known: {', '.join(list_models())})")
    return _REGISTRY[name]


def list_models() -> list[str]:
    """Registered variant names, sorted."""
    return sorted(_REGISTRY)


def describe_model(name: str) -> str:
    """The one-line description of variant ``name``."""
    doc = variant(name).builder.__doc__ or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def build_model(name: str, cfg: ModelConfig | None = None) -> LocalizationModel:
    """Build variant ``name`` from ``cfg`` (default: :data:`~prinet.models.config.TABLE_I`, the paper profile's
    model, Table I exactly); ``model.cfg.variant`` records ``name``."""
    spec = variant(name)
    cfg = cfg or TABLE_I
    if cfg.variant is not None and cfg.variant != name:
        raise ValueError(f"build_model: name {name!r} disagrees with ModelConfig.variant {cfg.variant!r}")
    model = spec.builder(dataclasses.replace(cfg, variant=name))
    model.stage1_roles, model.auxiliary_losses = spec.stage1, spec.auxiliary_losses
    model.add_class_head()
    return model


def base_of(cfg: ModelConfig) -> str:
    """The base estimate of eq. (11) under ``cfg``: ``"switch"`` (``gated_base`` and ``empty_fallback``),
    ``"gated"`` (``gated_base`` alone) or the paper's ``"image"``."""
    if cfg.gated_base:
        return "switch" if cfg.empty_fallback else "gated"
    return "image"


@register("prinet", stage1=("image", "depth"), auxiliary_losses=("img", "depth"))
def prinet(cfg: ModelConfig) -> LocalizationModel:
    """PRI-Net: stereo crops + box, 3DPCS depth, RAF fusion, variational IB, residual regression (Table I);
    the residual's base is gated under ``cfg.gated_base`` (the default; not in the paper)."""
    return PRINet(cfg, depth_input="geo", bottleneck="vib", base=base_of(cfg))


@register("prinet_mlp", stage1=("image", "depth"), auxiliary_losses=("img", "depth"))
def prinet_mlp(cfg: ModelConfig) -> LocalizationModel:
    """PRI-Net with the deterministic MLP bottleneck (Table II "MLP")."""
    return PRINet(cfg, depth_input="geo", bottleneck="mlp", base=base_of(cfg))


@register("prinet_gated", stage1=("image", "depth"), auxiliary_losses=("img", "depth"))
def prinet_gated(cfg: ModelConfig) -> LocalizationModel:
    """PRI-Net whose residual is added to a learned per-axis mix of y^c and y^l (not in the paper), whatever
    ``cfg.gated_base`` and ``cfg.empty_fallback`` say."""
    return PRINet(cfg, depth_input="geo", bottleneck="vib", base="gated")


# The PointNet has no single-modality run: only the image branch comes from stage 1.
@register("prinet_pointnet", stage1=("image",), auxiliary_losses=("img", "depth"))
def prinet_pointnet(cfg: ModelConfig) -> LocalizationModel:
    """Point-cloud baseline (section V-C): PointNet on the ROI-frustum points replaces 3DPCS + depth encoder."""
    return PRINet(cfg, depth_input="points", bottleneck="vib", base=base_of(cfg))


# The single-modality outputs *are* y^c / y^l: no auxiliary term counts them twice.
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


@register("depth_only", reads_image=False)
def depth_only(cfg: ModelConfig) -> LocalizationModel:
    """Depth Only: geometric tensor -> depth encoder -> depth head."""
    return DepthOnly(cfg)


@register("simple_concat", stage1=("image", "depth"), auxiliary_losses=("img", "depth"))
def simple_concat(cfg: ModelConfig) -> LocalizationModel:
    """Simple Concat: [x^c; x^l] regressed directly (no gating, no residual, no bottleneck)."""
    return SimpleConcat(cfg)
