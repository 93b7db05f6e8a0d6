"""``geo_stats``: the depth encoder's fc also reads the geometric tensor's channel means (not in the paper)."""

import dataclasses

import pytest
import torch

from prinet.models import ModelConfig, build_model, example_batch
from prinet.models.encoders import DepthEncoder, RunningStandardise, geo_channel_means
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
    plain, stats = (
        build_model(variant, dataclasses.replace(CFG, geo_stats=s, depth_prior=False)) for s in (False, True)
    )
    extra = sum(p.numel() for p in stats.parameters()) - sum(p.numel() for p in plain.parameters())
    # five more fc inputs; their standardisation has no parameters
    assert extra == linear(512 + 5, 128) - linear(512, 128) == 5 * 128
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
        build_model("prinet_pointnet", dataclasses.replace(CFG, geo_stats=s, depth_prior=s))
        for s in (False, True)
    )
    assert sum(p.numel() for p in stats.parameters()) == sum(p.numel() for p in plain.parameters())


def test_running_statistics_pool_every_training_batch_exactly():
    x = torch.randn(101, 3, dtype=torch.float64) * torch.tensor([1.0, 3.0, 0.5], dtype=torch.float64) + 7
    norm = RunningStandardise(3).double().train()
    for chunk in x.split(17):  # uneven batches, the last of 16
        norm(chunk)
    assert norm.count.item() == 101
    assert torch.allclose(norm.mean, x.mean(dim=0))
    assert torch.allclose(norm.var, x.var(dim=0, unbiased=False))


def test_a_sample_is_standardised_alike_in_training_and_in_evaluation():
    norm = RunningStandardise(2)
    norm.train()(torch.tensor([[0.0, 1.0], [2.0, 1.0]]))  # mean (1, 1), std (1, 0)
    x = torch.tensor([[3.0, 0.0]])
    after = norm.eval()(x)
    assert norm.count.item() == 2  # evaluation does not update
    # not the batch's own statistics (batch norm would give 0 here); a constant feature is scaled by
    # min_std, not divided by ~0
    assert torch.allclose(after, torch.tensor([[2.0, -1.0 / norm.min_std]]))
    stats_before = norm.mean.clone()
    norm.train()(torch.tensor([[1.0, 1.0]]))  # a batch of one sample updates and standardises
    assert torch.allclose(norm.mean, (2 * stats_before + torch.tensor([1.0, 1.0])) / 3)


def test_an_empty_batch_changes_nothing():
    norm = RunningStandardise(2).train()
    norm(torch.ones(4, 2))
    norm(torch.zeros(0, 2))
    assert norm.count.item() == 4 and torch.equal(norm.mean, torch.ones(2))


@pytest.mark.parametrize("variant", ["depth_only", "prinet", "prinet_gated", "simple_concat"])
def test_the_depth_prior_is_a_zero_line_on_the_channel_means_until_fitted(variant):
    plain, prior = (build_model(variant, dataclasses.replace(CFG, depth_prior=p)) for p in (False, True))
    extra = sum(p.numel() for p in prior.parameters()) - sum(p.numel() for p in plain.parameters())
    assert extra == linear(5, 3)
    prior.load_state_dict(plain.state_dict(), strict=False)  # the same weights, the prior at zero
    batch = example_batch(prior.cfg, batch_size=3)
    for m in (plain, prior):
        m.eval()
    with torch.no_grad():
        assert torch.allclose(prior.encode(batch).y_depth, plain.encode(batch).y_depth)
        prior.depth_head.prior.bias.fill_(1.0)
        assert torch.allclose(prior.encode(batch).y_depth, plain.encode(batch).y_depth + 1.0)


def test_depth_only_sends_the_channel_means_with_its_feature():
    model = build_model("depth_only", CFG).eval()
    batch = example_batch(model.cfg, batch_size=2)
    with torch.no_grad():
        model.depth_head.prior.weight.normal_()
        latent = model.encode(batch)
        assert latent.z.shape == (2, model.latent_dim) == (2, 128 + 5)
        assert torch.equal(model.regress(latent), latent.y_depth)  # the server needs z alone
        assert torch.equal(latent.z[:, 128:], model.depth_encoder.features(batch.geo)[1])


def test_a_depth_prior_needs_the_channel_means():
    with pytest.raises(ValueError, match="depth_prior: needs geo_stats"):
        dataclasses.replace(CFG, geo_stats=False)


def test_encoder_defaults_to_table1():
    assert DepthEncoder().fc.in_features == 512
