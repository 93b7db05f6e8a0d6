"""PRI-Net and its baselines (paper sections IV-A..IV-C, Table I); see docs/models.md.

``build_model(name, cfg)`` returns a :class:`LocalizationModel` with ``encode(batch) -> Latent`` (edge)
and ``regress(latent) -> (B, 3)`` (server); ``list_models()`` names the variants.
"""

from prinet.models.batch import Batch, example_batch
from prinet.models.bottleneck import kl_divergence
from prinet.models.network import DepthOnly, ImageOnly, Latent, LocalizationModel, PRINet, SimpleConcat
from prinet.models.profiles import PROFILES, ModelConfig, model_profile
from prinet.models.registry import build_model, describe_model, list_models, register

__all__ = [
    "PROFILES",
    "Batch",
    "DepthOnly",
    "ImageOnly",
    "Latent",
    "LocalizationModel",
    "ModelConfig",
    "PRINet",
    "SimpleConcat",
    "build_model",
    "describe_model",
    "example_batch",
    "kl_divergence",
    "list_models",
    "model_profile",
    "register",
]
