"""Parameter counts of every module and variant, derived here from Table I's layer arithmetic."""

import dataclasses

import pytest
from torch import nn

from prinet.models import ModelConfig, build_model
from prinet.models.backbone import resnet18_backbone
from prinet.models.encoders import DepthStem
from prinet.profiles import model_profile


def linear(n_in: int, n_out: int) -> int:
    return n_in * n_out + n_out


def conv(n_in: int, n_out: int, k: int, bias: bool = False) -> int:
    return n_in * n_out * k * k + (n_out if bias else 0)


def bn(c: int) -> int:
    return 2 * c  # weight and bias (running stats are buffers)


def basic_block(n_in: int, n_out: int) -> int:
    n = conv(n_in, n_out, 3) + bn(n_out) + conv(n_out, n_out, 3) + bn(n_out)
    return n + (conv(n_in, n_out, 1) + bn(n_out) if n_in != n_out else 0)  # 1x1 downsample


# ResNet18 without fc: conv1 7x7 + bn1, then 4 layers of 2 basic blocks.
RN18 = (
    conv(3, 64, 7)
    + bn(64)
    + sum(basic_block(a, b) + basic_block(b, b) for a, b in [(64, 64), (64, 128), (128, 256), (256, 512)])
)
# Table I, row by row.
BBOX_MLP = linear(8, 64) + linear(64, 128)
STEREO = RN18 + BBOX_MLP + linear(512 + 512 + 128, 256) + linear(256, 128)
STEM = conv(5, 16, 3) + bn(16) + conv(16, 32, 3) + bn(32) + conv(32, 3, 1, bias=True)
DEPTH = STEM + RN18 + linear(512, 128)
GATE = linear(256, 128) + linear(128, 128)
CROSS_FUSION = 2 * GATE
PRE_BRANCH = linear(256, 128)
IMAGE_HEAD = linear(128, 3)
DEPTH_HEAD = linear(128, 64) + linear(64, 3)
# Not in Table I: the quick profile's stereo_box adds the boxes' disparity as a 9th box-MLP input.
STEREO_BOX = linear(9, 64) - linear(8, 64)
# Not in Table I: the quick profile's geo_stats hands the depth encoder's fc the 5 channel means too
# (standardised without parameters), and its depth_prior maps them linearly into the depth head's estimate.
GEO_STATS = linear(512 + 5, 128) - linear(512, 128) + linear(5, 3)
# Not in Table I: prinet_gated's base gate. The quick profile's gated_base with empty_fallback switches on the
# depth view's point count instead (no parameters), so only prinet_gated has it.
BASE_GATE = linear(128, 3)
POINTNET = linear(3, 64) + linear(64, 64) + linear(64, 128) + linear(128, 1024) + linear(1024, 128)


def ib(k: int) -> int:
    return 2 * linear(128, k)  # mu and log sigma^2 heads


def regressor(k: int) -> int:
    return linear(k, 64) + linear(64, 3)


def prinet(k: int) -> int:
    return STEREO + DEPTH + CROSS_FUSION + PRE_BRANCH + ib(k) + IMAGE_HEAD + DEPTH_HEAD + regressor(k)


def count(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.fixture(scope="module")
def paper_prinet():
    return build_model("prinet", model_profile("paper"))


def test_resnet18_without_fc_matches_arithmetic_and_torchvision_figure():
    assert RN18 == 11_689_512 - linear(512, 1000)  # torchvision's published ResNet18 size minus its fc
    assert count(resnet18_backbone(None)) == RN18 == 11_176_512


def test_each_table1_module_count(paper_prinet):
    m = paper_prinet
    assert m.image_encoder.fc1.in_features == 1152 == 512 + 512 + 128
    assert count(m.image_encoder.bbox_mlp) == BBOX_MLP == 8_896
    assert count(m.image_encoder) == STEREO
    assert count(m.depth_encoder.stem) == STEM == 5_523
    assert count(m.depth_encoder) == DEPTH
    assert count(m.fusion.gate_c) == count(m.fusion.gate_l) == GATE == 49_408
    assert count(m.fusion) == CROSS_FUSION + PRE_BRANCH
    assert count(m.bottleneck) == ib(32) == 8_256
    assert count(m.image_head) == IMAGE_HEAD == 387
    assert count(m.depth_head) == DEPTH_HEAD == 8_451
    assert count(m.regressor) == regressor(32) == 2_307


def test_paper_prinet_k32_siamese_total(paper_prinet):
    assert count(paper_prinet) == prinet(32) == 22_912_284


def test_build_model_without_config_is_table1():
    # the docstring's promise: no config builds the paper profile's model, not ModelConfig()'s quick recipe
    model, paper = build_model("prinet"), model_profile("paper")
    assert model.cfg.at_sizes(paper.input_sizes) == dataclasses.replace(paper, variant="prinet")
    assert count(model) == 22_912_284 != count(build_model("prinet", ModelConfig()))


def test_stem_input_channels_follow_geo_channels():
    assert count(DepthStem(3)) == STEM - conv(5, 16, 3) + conv(3, 16, 3)


@pytest.mark.parametrize("k", [8, 16, 64])
def test_latent_dim_sweep_changes_only_bottleneck_and_regressor(k):
    assert (
        count(build_model("prinet", model_profile("quick", latent_dim=k)))
        == prinet(k) + STEREO_BOX + GEO_STATS
    )


def test_separate_resnets_add_one_resnet18():
    m = build_model("prinet", model_profile("quick", siamese=False))
    assert count(m) == prinet(32) + RN18 + STEREO_BOX + GEO_STATS


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("prinet_mlp", prinet(32) - ib(32) + linear(128, 32)),
        ("prinet_gated", prinet(32) + BASE_GATE),
        ("prinet_pointnet", prinet(32) - DEPTH + POINTNET),
        ("image_only", STEREO + IMAGE_HEAD),
        ("image_only_roi", RN18 + linear(1024, 256) + linear(256, 128) + IMAGE_HEAD),
        ("image_only_masked_full", RN18 + linear(512, 256) + linear(256, 128) + IMAGE_HEAD),
        ("depth_only", DEPTH + DEPTH_HEAD),
        ("simple_concat", STEREO + DEPTH + IMAGE_HEAD + DEPTH_HEAD + linear(256, 64) + linear(64, 3)),
    ],
)
def test_variant_totals(name, expected):
    # The profiles build the same modules at other input sizes; the quick one's box MLP has one more input
    # and its depth encoder's fc five more, its depth head a prior (the box prior is buffers, the switch has none).
    assert count(build_model(name, model_profile("paper"))) == expected
    box_mlp = name not in ("image_only_roi", "image_only_masked_full", "depth_only")
    geo = name in ("prinet_mlp", "prinet_gated", "depth_only", "simple_concat")
    assert (
        count(build_model(name, model_profile("quick")))
        == expected + box_mlp * STEREO_BOX + geo * GEO_STATS
        == (expected + box_mlp * 64 + geo * 658)
    )
    learned = dataclasses.replace(model_profile("quick"), empty_fallback=False)  # a learned gate instead
    gated = name in ("prinet_mlp", "prinet_pointnet")  # prinet_gated has its gate whatever the profile
    assert count(build_model(name, learned)) == expected + box_mlp * 64 + geo * 658 + gated * 387
