"""The named profiles, ``quick`` and ``paper``: one place for the cache, model and training parts of each.

- ``paper``: Table I exactly: 224 x 224 crops and depth views (ResNet18's AvgPool 7 -> 1 after layer4), k = 32,
  Drop(0.3) / Drop(0.2), the box MLP on the left box vector alone, the depth fc on the ResNet feature alone;
  trained by epochs with early stopping (``max_steps`` -1), meant for a GPU.
- ``quick``: the same modules and k at 64 x 64 (layer4 is 2 x 2), for the ``quick`` scenario on 2 CPU cores,
  with the default training recipe (400 steps per stage-1 run, 800 in stage 2), no dropout in the depth
  encoder, the boxes' stereo disparity in the box MLP (``stereo_box``: 64 more parameters) and the geometric
  tensor's channel means in the depth fc (``geo_stats``: 640 more), a least-squares line on them in the depth
  head (``depth_prior``: 18 more), PRI-Net's switch on the depth view's point count in place of eq. (11)'s image
  base (``gated_base`` with ``empty_fallback``: no parameters) and a box-size line in the image head (``box_prior``:
  buffers, no parameters; docs/accuracy.md).

Every value is written once, in the cache part: the model part takes its input sizes from it
(:func:`prinet.preprocess.cache.input_sizes`), exactly as ``prinet train`` takes them from a cache's
manifest, so a profile's model always fits its cache. Both profiles build the same modules, so parameter
counts do not depend on the profile except for those two options. This module sits at the top of the package
(it joins the cache, model and training configs); nothing below ``commands`` imports it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from prinet.models.config import TABLE_I, ModelConfig
from prinet.preprocess.cache import CacheConfig, input_sizes
from prinet.preprocess.detect import DetectorChoice, TruthDetectorConfig
from prinet.preprocess.roi import RoiConfig
from prinet.preprocess.sample import SampleConfig
from prinet.preprocess.splat import GeoConfig
from prinet.train.config import TrainConfig


@dataclass(frozen=True)
class Profile:
    """The cache, model and training configs of one named profile (the model's sizes are the cache's)."""

    name: str
    cache: CacheConfig
    model: ModelConfig
    train: TrainConfig


def _profile(name: str, cache: CacheConfig, model: ModelConfig, train: TrainConfig) -> Profile:
    return Profile(name, cache, model.at_sizes(input_sizes(cache.sample)), train)


PROFILES: dict[str, Profile] = {
    "quick": _profile(
        "quick",
        CacheConfig(
            sample=SampleConfig(
                roi=RoiConfig(crop_hw=(64, 64), context=2.0, min_size_px=16.0),
                # R = 64 fills the 64-px depth view from any hit with the nearest point's depth: with R = 2 the
                # depth feature grew with the number of hits (docs/accuracy.md; configs/cache/quick-r2.yaml).
                geo=GeoConfig(radius=64),
                depth_hw=(64, 64),
                max_points=256,
            ),
            # The quick scenario images at 1/4 of MMAUD's resolution: a detector that finds 2-px drones
            # at full resolution finds 0.5-px ones here.
            detector=DetectorChoice(truth=TruthDetectorConfig(min_box_px=0.5)),
            shard_size=128,
        ),
        ModelConfig(latent_dim=32),
        TrainConfig(),
    ),
    "paper": _profile(
        "paper",
        CacheConfig(
            sample=SampleConfig(
                roi=RoiConfig(crop_hw=(224, 224), context=2.0, min_size_px=32.0),
                geo=GeoConfig(radius=3),
                depth_hw=(224, 224),
                max_points=1024,
            )
        ),
        TABLE_I,  # Table I exactly
        # epochs with early stopping in both stages: MMAUD-sized data on a GPU; no class head (Table I)
        TrainConfig(max_steps=-1, fusion_max_steps=-1, class_steps=0, crop_epochs=0),
    ),
}


def profile(name: str) -> Profile:
    """The named profile (an unknown name lists the known ones)."""
    if name not in PROFILES:
        raise ValueError(f"profile: unknown {name!r} (known: {', '.join(PROFILES)})")
    return PROFILES[name]


def cache_profile(name: str) -> CacheConfig:
    """The cache part of profile ``name``."""
    return profile(name).cache


def model_profile(name: str, **overrides: object) -> ModelConfig:
    """The model part of profile ``name``, with optional field overrides (``latent_dim=8``)."""
    fields = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(
            f"model profile override: unknown key {unknown[0]!r} (known: {', '.join(sorted(fields))})"
        )
    return dataclasses.replace(profile(name).model, **overrides)


__all__ = ["PROFILES", "Profile", "cache_profile", "model_profile", "profile"]
