"""Registry behaviour and copying encoders between variants (the two-stage training of section V-A)."""

import re
from pathlib import Path

import pytest
import torch

from prinet.models import (
    ImageOnly,
    LocalizationModel,
    PRINet,
    build_model,
    describe_model,
    example_batch,
    list_models,
    register,
)
from prinet.profiles import model_profile

CFG = model_profile("quick")


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(
        ValueError, match="unknown model 'pri-net' \\(known: depth_only, image_only, .*simple_concat\\)"
    ):
        build_model("pri-net", CFG)


def test_build_records_the_variant_and_refuses_a_conflict():
    model = build_model("image_only", CFG)
    assert isinstance(model, LocalizationModel) and model.cfg.variant == "image_only"
    assert build_model("image_only", model.cfg).cfg == model.cfg
    with pytest.raises(ValueError, match="disagrees with ModelConfig.variant 'image_only'"):
        build_model("depth_only", model.cfg)


def test_register_refuses_a_duplicate_name():
    with pytest.raises(ValueError, match="'prinet' is already registered"):
        register("prinet")(lambda cfg: None)


def test_every_variant_has_a_description():
    for name in list_models():
        assert len(describe_model(name)) > 10, name


def test_stage_one_encoders_copy_into_prinet():
    torch.manual_seed(0)
    image, depth, fusion = (build_model(n, CFG) for n in ("image_only", "depth_only", "prinet"))
    copied = fusion.load_submodules(image.state_dict(), ("image_encoder.", "image_head."))
    copied += fusion.load_submodules(depth.state_dict(), ("depth_encoder.", "depth_head."))
    fused = fusion.state_dict()
    for source in (image.state_dict(), depth.state_dict()):
        for key, value in source.items():
            assert torch.equal(fused[key], value), key
    assert len(copied) == len(image.state_dict()) + len(depth.state_dict())
    # The two stages then agree on the branch outputs.
    batch = example_batch(CFG, 2)
    for m in (image, depth, fusion):
        m.eval()
    with torch.no_grad():
        latent = fusion.encode(batch)
        torch.testing.assert_close(latent.y_img, image(batch))
        torch.testing.assert_close(latent.y_depth, depth(batch))


def test_load_submodules_errors():
    fusion = build_model("prinet", CFG)
    roi_only = build_model("image_only_roi", CFG)
    with pytest.raises(
        ValueError, match=r"image_encoder.fc1.weight: expected shape \(256, 1024\), found \(256, 1152\)"
    ):
        roi_only.load_submodules(fusion.state_dict(), ("image_encoder.",))
    with pytest.raises(ValueError, match=r"lacks 4 keys, e.g. \['image_encoder.bbox_mlp.0.weight'"):
        fusion.load_submodules(roi_only.state_dict(), ("image_encoder.",))
    with pytest.raises(ValueError, match="nothing under"):
        roi_only.load_submodules(fusion.state_dict(), ("depth_encoder.",))


def test_docs_table_matches_the_registry_and_parameter_counts():
    docs = Path(__file__).resolve().parents[2] / "docs" / "models.md"
    section = docs.read_text().split("## Parameter counts per variant")[1].split("\n## ")[0]
    rows = re.findall(r"^\| `(\w+)` \| ([\d,]+) \|", section, flags=re.M)
    assert sorted(name for name, _ in rows) == list_models()
    for name, documented in rows:
        model = build_model(name, model_profile("paper"))  # Table I; quick adds stereo_box's 64
        assert sum(p.numel() for p in model.parameters()) == int(documented.replace(",", "")), name


def test_variant_options_are_validated():
    with pytest.raises(ValueError, match="ImageOnly strategy: expected one of .*found 'full'"):
        ImageOnly(CFG, strategy="full")
    with pytest.raises(ValueError, match="found 'lidar', 'vib'"):
        PRINet(CFG, depth_input="lidar")
