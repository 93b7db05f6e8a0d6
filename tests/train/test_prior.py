"""``fit_depth_prior`` / ``fit_box_prior``: the heads' priors are the least-squares lines of the training targets on
the standardised channel means / box size features, fitted before the first step."""

import dataclasses

import numpy as np
import pytest
import torch

from prinet.models import ModelConfig, build_model
from prinet.preprocess.cache import Cache
from prinet.preprocess.splat import CHANNELS
from prinet.train.baselines import BoxFit
from prinet.train.data import NO_NOISE
from prinet.train.prior import EMPTIED, fit_box_prior, fit_depth_prior, fit_image_trust, fit_residual_trust
from prinet.train.targets import TargetSpace

CFG = ModelConfig(crop_hw=(64, 64), depth_hw=(64, 64), max_points=16)


def space_of(cache: Cache, idx: np.ndarray) -> TargetSpace:
    bbox = cache.column("bbox")[idx]
    return TargetSpace.fit("ray", cache.target[idx], bbox, cache.rectified_left, cache.rect_from_lidar)


def test_the_prior_is_the_least_squares_line_by_numpy(tiny_cache):
    cache = Cache(tiny_cache)
    idx = np.arange(len(cache))
    space = space_of(cache, idx)
    model = build_model("depth_only", dataclasses.replace(CFG, geo_channels=len(CHANNELS)))
    rmse = fit_depth_prior(model, cache, idx, space)

    seen = idx[cache.column("n_points") > 0]
    geo = cache.read(seen, ("geo",))["geo"].astype(np.float64)  # (N, C, H, W)
    covered = np.maximum((geo != 0).sum(axis=(2, 3)), 1)
    means = geo.sum(axis=(2, 3)) / covered  # by hand: each channel over its nonzero pixels
    norm = model.depth_encoder.stats_norm
    assert norm.count.item() == len(seen)
    assert np.allclose(norm.mean.numpy(), means.mean(axis=0), atol=1e-6)
    assert np.allclose(norm.var.numpy(), means.var(axis=0), atol=1e-6)
    s = (means - means.mean(axis=0)) / np.maximum(means.std(axis=0), norm.min_std)
    y = space.encode(
        torch.as_tensor(cache.target[seen], dtype=torch.float64),
        torch.as_tensor(cache.column("bbox")[seen], dtype=torch.float64),
    ).numpy()
    design = np.hstack([s, np.ones((len(s), 1))])
    solution, *_ = np.linalg.lstsq(design, y, rcond=None)
    prior = model.depth_head.prior
    assert np.allclose(prior.weight.detach().numpy(), solution[:-1].T, atol=1e-4)
    assert np.allclose(prior.bias.detach().numpy(), solution[-1], atol=1e-4)
    assert rmse == pytest.approx(np.sqrt(((design @ solution - y) ** 2).mean()), rel=1e-4)
    # no worse than the training mean (0 in standardised units, RMSE ~1 per axis on these targets)
    assert rmse < np.sqrt((y**2).mean())


def test_models_without_a_prior_are_left_alone(tiny_cache):
    cache = Cache(tiny_cache)
    idx = np.arange(len(cache))
    for name, cfg in (("image_only", CFG), ("depth_only", dataclasses.replace(CFG, depth_prior=False))):
        model = build_model(name, cfg)
        before = {k: v.clone() for k, v in model.state_dict().items()}
        assert fit_depth_prior(model, cache, idx, space_of(cache, idx)) is None
        assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())


def test_no_sample_with_a_point_is_one_clear_error(tiny_cache):
    cache = Cache(tiny_cache)
    empty = np.flatnonzero(cache.column("n_points") == 0)
    with pytest.raises(ValueError, match="no training sample has a LiDAR point"):
        fit_depth_prior(build_model("depth_only", CFG), cache, empty, space_of(cache, np.arange(len(cache))))


def test_the_box_prior_is_the_least_squares_line_on_the_box_size(tiny_cache):
    cache = Cache(tiny_cache)
    idx = np.arange(len(cache))
    space = space_of(cache, idx)
    model = build_model("image_only", CFG)
    rmse = fit_box_prior(model, cache, idx, space)

    bbox = cache.column("bbox").astype(np.float64)
    s = np.sqrt(bbox[:, 6] * bbox[:, 7])  # by hand: the geometric mean of the normalised width and height
    f = np.stack([1 / s, np.log(s)], axis=1)
    f = (f - f.mean(0)) / f.std(0, ddof=1)
    y = space.encode(torch.as_tensor(cache.target, dtype=torch.float64), torch.as_tensor(bbox)).numpy()
    design = np.hstack([f, np.ones((len(f), 1))])
    solution, *_ = np.linalg.lstsq(design, y, rcond=None)
    assert rmse == pytest.approx(np.sqrt(((design @ solution - y) ** 2).mean()), rel=1e-4)
    assert rmse < np.sqrt((y**2).mean())
    # the head adds exactly that line to its own output: with the linear layer zeroed, the head is the line
    head = model.image_head
    with torch.no_grad():
        head.fc.weight.zero_()
        head.fc.bias.zero_()
        out = head(torch.zeros(len(bbox), 128), torch.as_tensor(bbox, dtype=torch.float32)).numpy()
    assert np.allclose(out, design @ solution, atol=1e-4)


def test_models_without_a_box_prior_are_left_alone(tiny_cache):
    cache = Cache(tiny_cache)
    idx = np.arange(len(cache))
    for name, cfg in (
        ("depth_only", CFG),
        ("image_only", dataclasses.replace(CFG, box_prior=False)),
        ("image_only_roi", CFG),  # no box vector, no box prior
    ):
        model = build_model(name, cfg)
        before = {k: v.clone() for k, v in model.state_dict().items()}
        assert fit_box_prior(model, cache, idx, space_of(cache, idx)) is None
        assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())


def test_the_image_trust_is_the_clamped_least_squares_scale_of_the_departure_from_the_anchor(
    tiny_cache, monkeypatch
):
    cache = Cache(tiny_cache)
    idx = np.arange(len(cache))
    space = space_of(cache, idx)
    model = build_model("image_only", CFG)
    fit_box_prior(model, cache, idx, space)
    prior = model.image_head.prior
    assert bool(prior.ranged)  # a ray space: box_fit is the anchor
    with torch.no_grad():  # the synthetic targets lie on box_fit's ray: move it, so that it needs correcting
        prior.range_map[:, 0].add_(0.3)
        prior.range_coef[0].add_(0.2)
    bbox = torch.as_tensor(cache.column("bbox")[idx], dtype=torch.float32)
    y = space.encode(torch.as_tensor(cache.target[idx], dtype=torch.float64), bbox.double())
    needed = (
        y - prior.anchor(bbox).double()
    ).numpy()  # what the head must add to box_fit to hit every target
    noise = np.random.default_rng(0).standard_normal(needed.shape)
    # a network whose estimate departs from the anchor by half the needed amount on x, by the needed one plus noise
    # on y, by its negative on z
    departure = np.stack([0.5 * needed[:, 0], needed[:, 1] + noise[:, 1], -needed[:, 2]], axis=1)
    by_index = {int(i): torch.as_tensor(d, dtype=torch.float32) for i, d in zip(idx, departure)}

    def image_estimate(batch):  # the head's answer at its trust, for the full estimate anchor + departure
        anchor = prior.anchor(batch.bbox)
        full = anchor + torch.stack([by_index[int(i)] for i in batch.index])
        return full + (1 - prior.trust) * (anchor - full)

    encode = model.encode
    monkeypatch.setattr(model, "encode", lambda b: dataclasses.replace(encode(b), y_img=image_estimate(b)))
    trust = fit_image_trust(model, cache, idx, space)
    d, n = departure, needed  # by hand: argmin_a |n - a d|^2 per axis, clamped to [0, 1]
    expected = np.clip((d * n).sum(0) / (d * d).sum(0), 0, 1)
    assert trust == pytest.approx(expected.tolist(), abs=1e-5)
    assert trust[0] == 1.0 and trust[2] == 0.0 and 0 < trust[1] < 1  # 2 (clamped), -1 (clamped), shrunk
    assert prior.trust.tolist() == pytest.approx(trust)


def test_the_anchor_is_box_fit_and_the_head_answers_it_at_zero_trust(tiny_cache):
    cache = Cache(tiny_cache)
    idx = np.arange(len(cache))
    space = space_of(cache, idx)
    model = build_model("image_only", CFG).eval()
    fit_box_prior(model, cache, idx, space)
    bbox = cache.column("bbox")[idx]
    reference = BoxFit(cache.rectified_left, cache.rect_from_lidar).fit(bbox, cache.target[idx]).predict(bbox)
    head, prior = model.image_head, model.image_head.prior
    anchor = space.decode(
        prior.anchor(torch.as_tensor(bbox)).double(), torch.as_tensor(bbox).double()
    ).numpy()
    np.testing.assert_allclose(anchor, reference, atol=2e-4 * np.abs(reference).max())
    x_c = torch.randn(len(idx), 128)
    b = torch.as_tensor(bbox)
    with torch.no_grad():
        full = prior(b) + head.fc(x_c)
        assert torch.equal(head(x_c, b), full)  # full trust (training): the full estimate, bit for bit
        prior.trust.copy_(torch.tensor([0.0, 0.25, 1.0]))
        mixed = head(x_c, b)
    anchor = prior.anchor(b)
    torch.testing.assert_close(mixed[:, 0], anchor[:, 0])
    torch.testing.assert_close(mixed[:, 1], anchor[:, 1] + 0.25 * (full[:, 1] - anchor[:, 1]))
    torch.testing.assert_close(mixed[:, 2], full[:, 2])
    # a lidar target space has no closed form here: the line stays the anchor
    lidar = TargetSpace.fit("lidar", cache.target, bbox, cache.rectified_left, cache.rect_from_lidar)
    other = build_model("image_only", CFG)
    fit_box_prior(other, cache, idx, lidar)
    assert not bool(other.image_head.prior.ranged)
    torch.testing.assert_close(other.image_head.prior.anchor(b), other.image_head.prior(b))


def test_a_checkpoint_without_the_trust_or_the_anchor_loads_with_full_trust_and_the_line():
    model = build_model("image_only", CFG)
    later = ("prior.trust", "prior.ranged", "prior.range_coef", "prior.range_map")
    state = {k: v for k, v in model.state_dict().items() if not k.endswith(later)}
    prior = model.image_head.prior
    prior.trust.zero_()
    prior.ranged.fill_(True)
    prior.range_coef.fill_(1.0)
    model.load_state_dict(state)  # a version-9 state dict: strict loading still succeeds
    assert prior.trust.tolist() == [1.0, 1.0, 1.0]
    assert not bool(prior.ranged) and prior.range_coef.tolist() == [0.0, 0.0]
    bbox = torch.rand(4, 8) * 0.1 + 0.01
    x_c = torch.randn(4, 128)
    with torch.no_grad():
        prior.trust.copy_(torch.tensor([0.0, 0.5, 1.0]))  # the behaviour then: line + trust * fc
        torch.testing.assert_close(
            model.image_head(x_c, bbox), prior(bbox) + prior.trust * model.image_head.fc(x_c)
        )
    fusion = build_model("prinet", CFG)
    fusion.image_head.prior.trust.zero_()
    fusion.load_stage1("image", state)  # and stage 2 copies it from an old stage-1 run
    assert fusion.image_head.prior.trust.tolist() == [1.0, 1.0, 1.0]


def test_the_residual_trust_is_the_clamped_least_squares_scale_of_the_switch_s_residual(
    tiny_cache, monkeypatch
):
    cache = Cache(tiny_cache)
    idx = np.arange(len(cache))
    space = space_of(cache, idx)
    model = build_model("prinet", dataclasses.replace(CFG, geo_channels=len(CHANNELS))).eval()
    assert model.fallback and fit_residual_trust(build_model("prinet_gated", CFG), cache, idx, space) is None
    encode, seen_batch = model.encode, {}

    def encode_and_remember(batch):
        seen_batch["index"] = batch.index
        return encode(batch)

    monkeypatch.setattr(model, "encode", encode_and_remember)
    with (
        torch.inference_mode()
    ):  # the fit reads every view emptied: the base is the image estimate throughout
        base = torch.cat([encode(b).base for b in _batches(cache, idx, EMPTIED)]).double()
        image = torch.cat([encode(b).y_img for b in _batches(cache, idx)]).double()
    torch.testing.assert_close(base, image)
    y = space.encode(
        torch.as_tensor(cache.target[idx]).double(), torch.as_tensor(cache.column("bbox")[idx]).double()
    )
    needed = (y - base).numpy()  # what the residual would have to add to hit every target
    # on y the needed one plus an error orthogonal to it and as large: the least-squares scale is 1/2 exactly
    error = np.random.default_rng(1).standard_normal(len(needed))
    error -= needed[:, 1] * (error @ needed[:, 1]) / (needed[:, 1] @ needed[:, 1])
    error *= np.linalg.norm(needed[:, 1]) / np.linalg.norm(error)
    # a residual twice the needed one on x (scale 1/2), that one plus the error on y (1/2), its negative on z (0)
    residual = np.stack([2.0 * needed[:, 0], needed[:, 1] + error, -needed[:, 2]], axis=1)
    by_index = {int(i): torch.as_tensor(r, dtype=torch.float32) for i, r in zip(idx, residual)}
    regressor = model.regressor
    monkeypatch.setattr(
        regressor,
        "correction",
        lambda z: regressor.trust * torch.stack([by_index[int(i)] for i in seen_batch["index"]]),
    )
    trust = fit_residual_trust(model, cache, idx, space)
    expected = np.clip((residual * needed).sum(0) / (residual * residual).sum(0), 0, 1)
    assert trust == pytest.approx(expected.tolist(), abs=1e-5)
    assert trust == pytest.approx([0.5, 0.5, 0.0], abs=1e-5)
    assert regressor.trust.tolist() == pytest.approx(trust)


def test_the_switch_answers_its_image_estimate_on_an_empty_view_where_the_residual_is_not_trusted(tiny_cache):
    cache = Cache(tiny_cache)
    model = build_model("prinet", dataclasses.replace(CFG, geo_channels=len(CHANNELS))).eval()
    batch = next(iter(_batches(cache, np.arange(8))))
    with torch.no_grad():
        model.regressor.residual.fc2.weight.normal_(std=1.0)  # a residual that moves the answer
        latent = model.encode(batch)
        latent.seen = torch.zeros_like(latent.seen)  # every view empty: the image estimate plus the residual
        full = model.regress(latent)
        model.regressor.trust.copy_(torch.tensor([0.0, 0.5, 1.0]))
        scaled = model.regress(latent)
    residual = full - latent.base  # the base is y^l where the view held a point: the residual adds to it
    assert residual.abs().min() > 0
    torch.testing.assert_close(scaled, latent.base + residual * torch.tensor([0.0, 0.5, 1.0]))
    state = {k: v for k, v in model.state_dict().items() if k != "regressor.trust"}
    model.load_state_dict(
        state
    )  # a state dict from before the trust: strict loading succeeds, with full trust
    assert model.regressor.trust.tolist() == [1.0, 1.0, 1.0]


def _batches(cache: Cache, idx: np.ndarray, noise=NO_NOISE):
    from torch.utils.data import DataLoader

    from prinet.preprocess.dataset import CacheDataset, collate_batches

    return DataLoader(CacheDataset(cache, idx, noise=noise), batch_size=64, collate_fn=collate_batches)
