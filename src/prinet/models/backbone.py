"""ResNet18 feature extractor (``RN18[:-1]`` of Table I) and its pretrained weights.

``pretrained`` is ``None`` (random init), ``"imagenet"`` (torchvision's ``ResNet18_Weights.IMAGENET1K_V1``,
downloaded or read from the torch hub cache) or a path to a torchvision-layout ResNet18 state dict
(``conv1.weight`` … ``layer4.1.bn2.bias``; ``fc.*`` keys are allowed and ignored). Nothing is ever
downloaded unless ``"imagenet"`` is asked for and the file is missing from the cache.
"""

from __future__ import annotations

import logging
import os
import pickle
import urllib.error
from pathlib import Path
from urllib.parse import urlparse

import torch
from torch import nn
from torchvision.models import ResNet, ResNet18_Weights, resnet18

log = logging.getLogger(__name__)

FEATURE_DIM = 512
"""Width of the ResNet18 average-pooled feature (``RN18[:-1]``)."""

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def imagenet_cache_file() -> Path:
    """Where torchvision looks for the ImageNet ResNet18 weights (``$TORCH_HOME/hub/checkpoints/...``)."""
    name = os.path.basename(urlparse(ResNet18_Weights.IMAGENET1K_V1.url).path)
    return Path(torch.hub.get_dir()) / "checkpoints" / name


def load_imagenet_state() -> dict[str, torch.Tensor]:
    """ImageNet ResNet18 weights through torchvision's weight API; offline and uncached -> ValueError."""
    weights = ResNet18_Weights.IMAGENET1K_V1
    cache_file = imagenet_cache_file()
    try:
        return weights.get_state_dict(progress=False, check_hash=True)
    except (urllib.error.URLError, OSError, RuntimeError) as exc:
        raise ValueError(
            f"pretrained='imagenet': cannot download {weights.url} ({exc}); place that file at "
            f"{cache_file} (the torch hub cache, set by TORCH_HOME) or use pretrained=PATH / null"
        ) from exc


def load_state_file(path: str | Path) -> dict[str, torch.Tensor]:
    """A ResNet18 state dict from ``path`` (``weights_only=True``: no pickled code is run)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"pretrained: no such weights file {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, OSError, EOFError, pickle.UnpicklingError) as exc:
        raise ValueError(f"pretrained: {path} is not a loadable torch state dict ({exc})") from exc
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"pretrained: {path} must hold a dict of tensors, found {type(state).__name__}")
    return state


def resnet18_backbone(pretrained: str | None = None) -> ResNet:
    """ResNet18 without its classifier: ``(B, 3, H, W) -> (B, 512)`` (conv1 … layer4, global average pool).

    ``fc`` is replaced by an identity so the state dict keeps torchvision's names (``conv1.weight`` …),
    and any input size works (adaptive pooling; Table I's ``AvgPool 7->1`` at 224x224).

    Shapes: (B, 3, H, W) -> (B, 512)
    """
    net = resnet18(weights=None)
    net.fc = nn.Identity()
    if pretrained is None:
        return net
    if pretrained == "imagenet":
        state, source = load_imagenet_state(), str(imagenet_cache_file())
    else:
        state, source = load_state_file(pretrained), str(pretrained)
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    try:
        result = net.load_state_dict(state, strict=False)
    except RuntimeError as exc:  # a tensor of the wrong shape
        raise ValueError(f"pretrained: {source} does not fit ResNet18 ({exc})") from exc
    if result.missing_keys or result.unexpected_keys:
        raise ValueError(
            f"pretrained: {source} is not a torchvision ResNet18 state dict "
            f"(missing {result.missing_keys[:3]}, unexpected {result.unexpected_keys[:3]})"
        )
    log.info("loaded ResNet18 weights from %s", source)
    return net
