"""One profile per name: the cache part holds every size, and the model part (and a trained model) follows it."""

import dataclasses

import pytest

from prinet.models import build_model, list_models, variant
from prinet.models.network import STAGE1_ROLES
from prinet.models.registry import register
from prinet.preprocess.cache import Cache, input_sizes
from prinet.profiles import cache_profile, model_profile, profile
from prinet.train.fit import resolve_model_config
from tests.fixtures.synthetic_cache import make_synthetic_cache


@pytest.mark.parametrize("name", ["quick", "paper"])
def test_the_model_part_takes_its_sizes_from_the_cache_part(name):
    p = profile(name)
    assert p.name == name and cache_profile(name) is p.cache
    assert model_profile(name) == p.model and p.model.input_sizes == input_sizes(p.cache.sample)


def test_profile_sizes_as_the_paper_and_the_cpu_need_them():
    assert model_profile("paper").crop_hw == model_profile("paper").depth_hw == (224, 224)
    assert model_profile("quick").crop_hw == model_profile("quick").depth_hw == (64, 64)
    assert (model_profile("quick").max_points, model_profile("paper").max_points) == (256, 1024)
    with pytest.raises(ValueError, match=r"unknown 'fast' \(known: quick, paper\)"):
        profile("fast")


def test_a_model_trained_on_a_cache_gets_the_cache_sizes(tmp_path):
    cache = Cache(make_synthetic_cache(tmp_path / "c", n_sequences=2, per_sequence=2, profile="quick"))
    assert resolve_model_config(cache) == model_profile("quick")
    assert resolve_model_config(cache, latent_dim=8) == model_profile("quick", latent_dim=8)
    other_points = dataclasses.replace(model_profile("quick"), max_points=3)
    assert resolve_model_config(cache, other_points).max_points == 256  # the cache's, always


def test_each_variant_declares_roles_that_its_modules_have():
    cfg = model_profile("quick")
    for name in list_models():
        spec = variant(name)
        model = build_model(name, cfg)
        assert (model.stage1_roles, model.auxiliary_losses) == (spec.stage1, spec.auxiliary_losses)
        keys = model.state_dict().keys()
        for role in spec.stage1:
            assert all(any(k.startswith(p) for k in keys) for p in STAGE1_ROLES[role].prefixes), (name, role)
    assert variant("prinet").stage1 == ("image", "depth") and variant("prinet_pointnet").stage1 == ("image",)
    assert variant("image_only").auxiliary_losses == () and variant("prinet").auxiliary_losses == (
        "img",
        "depth",
    )
    with pytest.raises(ValueError, match="unknown stage-1 role or auxiliary loss 'lidar'"):
        register("new_variant", stage1=("lidar",))
    assert "new_variant" not in list_models()


def test_the_r2_cache_config_is_the_quick_cache_with_radius_2():
    """configs/cache/quick-r2.yaml (docs/accuracy.md) loads strictly and differs from quick only in R."""
    from pathlib import Path

    from prinet.config import load_yaml
    from prinet.preprocess.cache import CacheConfig

    path = Path(__file__).resolve().parents[1] / "configs" / "cache" / "quick-r2.yaml"
    quick = cache_profile("quick")
    assert quick.sample.geo.radius == 64
    geo = dataclasses.replace(quick.sample.geo, radius=2)
    assert load_yaml(CacheConfig, path) == dataclasses.replace(
        quick, sample=dataclasses.replace(quick.sample, geo=geo)
    )
