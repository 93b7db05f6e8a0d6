"""``geo_stats``: the depth encoder's fc also reads the geometric tensor's channel means (not in the paper)."""

import dataclasses

import pytest
import torch

from prinet.models import ModelConfig, build_model, example_batch
from prinet.models.encoders import DepthEncoder, geo_channel_means
from tests.models.test_table1_param_counts import linear

CFG = ModelConfig(crop_hw=(64, 64), depth_hw=(64, 64), max_points=16)


def test_channel_means_over_the_nonzero_pixels_by_hand():
    geo = torch.zeros(2, 2, 4, 4)
    geo[0, 0, 0, :2] = torch.tensor([0.2, 0.4])  # two covered pixels: mean 0.3, not 0.6 / 16
    geo[0, 1] = 0.5  # every pixel
    # sample 1 is empty: 0, not a division by zero
    assert torch.allclose(geo_channel_means(geo), torch.tensor([[0.3, 0.5], [0.0, 0.0]]))


@pytest.mark.parametrize("variant", ["depth_only", "prinet", "prinet_gated", "simple_concat"])
def test_five_more_fc_inputs_and_the_depth_level_reaches_the_output(variant):
    plain, stats = (build_model(variant, dataclasses.replace(CFG, geo_stats=s)) for s in (False, True))
    extra = sum(p.numel() for p in stats.parameters()) - sum(p.numel() for p in plain.parameters())
    # five more fc inputs and their batch norm
    assert extra == linear(512 + 5, 128) - linear(512, 128) + 2 * 5 == 5 * 128 + 10
    assert stats.depth_encoder.fc.in_features == 512 + 5
    batch = example_batch(stats.cfg, batch_size=3)
    stats.eval()
    with torch.no_grad():
        # The same view 1 m nearer everywhere it is covered: the channel means move with it.
        depth = batch.geo[:, :1]
        nearer = dataclasses.replace(
            batch, geo=torch.cat([torch.where(depth > 0, depth - 0.01, depth), batch.geo[:, 1:]], dim=1)
        )
        assert not torch.allclose(stats(batch), stats(nearer))


def test_the_point_branch_has_no_geometric_tensor_to_summarise():
    plain, stats = (
        build_model("prinet_pointnet", dataclasses.replace(CFG, geo_stats=s)) for s in (False, True)
    )
    assert sum(p.numel() for p in stats.parameters()) == sum(p.numel() for p in plain.parameters())


def test_a_training_batch_of_one_sample_uses_the_running_statistics():
    encoder = DepthEncoder(geo_stats=True).train()
    encoder.stats_norm.running_mean += 0.5  # as after some training
    geo = torch.rand(1, 5, 64, 64)
    assert encoder(geo).shape == (1, 128)  # BatchNorm1d alone refuses one sample in training mode
    train_mode = encoder._normalised_stats(geo)
    assert torch.equal(encoder.stats_norm.running_mean, torch.full((5,), 0.5))  # not updated by it
    assert torch.allclose(train_mode, encoder.eval()._normalised_stats(geo))


def test_encoder_defaults_to_table1():
    assert DepthEncoder().fc.in_features == 512
