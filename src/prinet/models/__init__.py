"""PRI-Net and its baselines (paper sections IV-A..IV-C, Table I); see docs/models.md.

``build_model(name, cfg)`` returns a :class:`LocalizationModel` with ``encode(batch) -> Latent`` (edge)
and ``regress(latent) -> (B, 3)`` (server); ``list_models()`` names the variants, ``variant(name)`` tells
what a variant declared at registration (stage-1 roles, auxiliary losses). The cache field table the
``Batch`` derives from is :data:`FIELDS`.
"""

from prinet.fields import BATCH_FIELDS, FIELDS, Field, InputSizes, field_shapes
from prinet.models.baselines import DepthOnly, ImageOnly, SimpleConcat
from prinet.models.batch import Batch, example_batch
from prinet.models.bottleneck import kl_divergence
from prinet.models.config import ModelConfig
from prinet.models.network import (
    AUXILIARY_LOSSES,
    STAGE1_ROLES,
    Latent,
    LocalizationModel,
    PRINet,
    Stage1Role,
)
from prinet.models.registry import Variant, build_model, describe_model, list_models, register, variant

__all__ = [
    "AUXILIARY_LOSSES",
    "BATCH_FIELDS",
    "FIELDS",
    "STAGE1_ROLES",
    "Batch",
    "DepthOnly",
    "Field",
    "ImageOnly",
    "InputSizes",
    "Latent",
    "LocalizationModel",
    "ModelConfig",
    "PRINet",
    "SimpleConcat",
    "Stage1Role",
    "Variant",
    "build_model",
    "describe_model",
    "example_batch",
    "field_shapes",
    "kl_divergence",
    "list_models",
    "register",
    "variant",
]
