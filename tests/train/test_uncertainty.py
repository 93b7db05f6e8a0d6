"""The per-frame sigma table: regimes and range bins, the quantile pair, fallbacks, the file round trip."""

import dataclasses
import json

import numpy as np
import pytest

from prinet.train.uncertainty import (
    RANGE_EDGES_M,
    SigmaTable,
    calibrate_ray,
    calibrate_sigma,
    coverage,
    ray_parts,
    sigma_scale,
)


def _errors(rng, n, scale):
    return rng.normal(0.0, scale, (n, 3))


def test_sigma_scale_is_the_gaussian_sigma_of_gaussian_errors_and_covers_heavy_tails():
    rng = np.random.default_rng(0)
    gauss = rng.normal(0.0, [0.1, 0.5, 2.0], (200_000, 3))
    np.testing.assert_allclose(sigma_scale(gauss), [0.1, 0.5, 2.0], rtol=0.01)
    # 90 % at 0.1 m, 10 % wrong boxes at 2 m: q68 alone would give ~0.1 m and put the tails at 20 sigma
    heavy = np.where(
        rng.random((100_000, 1)) < 0.9, rng.normal(0, 0.1, (100_000, 3)), rng.normal(0, 2, (100_000, 3))
    )
    s = sigma_scale(heavy)
    within2 = (np.abs(heavy) <= 2 * s).mean(axis=0)
    assert np.all(within2 >= 0.95 - 0.005), within2
    assert np.all((np.abs(heavy) <= s).mean(axis=0) >= 0.68)


def test_calibrate_sigma_separates_regimes_and_range_bins():
    rng = np.random.default_rng(1)
    n = 4000
    target = rng.uniform(-1, 1, (n, 3)) * 25 + np.array([0, 0, 20])
    empty = rng.random(n) < 0.25
    far = np.linalg.norm(target, axis=1) > 20
    scale = np.where(empty, 2.0, np.where(far, 0.3, 0.1))[:, None]
    pred = target + rng.normal(0, 1, (n, 3)) * scale
    table = calibrate_sigma(pred, target, empty, np.zeros(3), np.full(3, 7.0))
    sig = table(pred, empty)
    near_pts = ~empty & (np.linalg.norm(pred, axis=1) < 10)
    assert np.allclose(sig[near_pts], 0.1, rtol=0.15)
    assert np.allclose(sig[empty], 2.0, rtol=0.2)
    cal = coverage(pred, target, sig)
    for axis in "xyz":
        assert 0.64 <= cal["within_1sigma"][axis] <= 0.74
        assert 0.92 <= cal["within_2sigma"][axis] <= 0.98


def test_a_regime_without_samples_takes_the_ceiling_and_small_bins_their_regime():
    rng = np.random.default_rng(2)
    target = rng.normal(0, 1, (300, 3)) + [0, 0, 15]
    pred = target + rng.normal(0, 0.2, (300, 3))
    table = calibrate_sigma(
        pred, target, np.zeros(300, bool), np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0])
    )
    assert table.sigma_m["no_points"] == ((4.0, 5.0, 6.0),) * (len(RANGE_EDGES_M) - 1)
    assert table.counts["points"] == (0, 300, 0, 0)
    pooled = tuple(table.sigma_m["points"][1])
    assert table.sigma_m["points"][0] == pooled == table.sigma_m["points"][3]  # empty bins: the pooled value
    np.testing.assert_array_equal(table(np.array([[0, 0, 15.0]]), np.array([True])), [[4.0, 5.0, 6.0]])
    # by default the ceiling is the RMS of predicting the prior on these targets
    prior = np.array([1.0, 2.0, 3.0])
    default = calibrate_sigma(pred, target, np.zeros(300, bool), prior)
    ceiling = np.sqrt(np.mean((target - prior) ** 2, axis=0))
    np.testing.assert_allclose(default.sigma_m["no_points"][0], ceiling)
    np.testing.assert_allclose(default.prior_sigma_m, ceiling)


def test_the_table_round_trips_and_a_broken_one_is_refused():
    rng = np.random.default_rng(3)
    target = rng.normal(0, 5, (200, 3)) + [0, 0, 20]
    pred = target + rng.normal(0, 0.3, (200, 3))
    table = calibrate_sigma(pred, target, rng.random(200) < 0.5, np.zeros(3), np.ones(3), source="test")
    d = json.loads(json.dumps(table.to_dict(), allow_nan=False))  # as the file holds it
    assert SigmaTable.from_dict(d, "x.json") == table
    d["sigma_m"]["points"][0] = [0.1, -1.0, 0.2]
    with pytest.raises(ValueError, match="x.json: sigma_m.points"):
        SigmaTable.from_dict(d, "x.json")
    with pytest.raises(ValueError, match="y.json: not an uncertainty table"):
        SigmaTable.from_dict({"edges_m": [0, 1]}, "y.json")
    with pytest.raises(ValueError, match="2 positions but 1 empty"):
        table(np.zeros((2, 3)), np.zeros(1, bool))


def _image_only(rng, n, centre, radial, lateral):
    """Targets at 15-35 m about the camera, and estimates off them by ``radial`` along the ray and ``lateral``
    across it (standard deviations, metres)."""
    u = rng.normal(0, 1, (n, 3)) * [0.3, 0.3, 0.0] + [0, 0, 1]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    target = centre + u * rng.uniform(15, 35, (n, 1))
    across = rng.normal(0, lateral, (n, 3))
    across -= (across * u).sum(1, keepdims=True) * u  # perpendicular to the ray
    return target, target + u * rng.normal(0, radial, (n, 1)) + across


def test_ray_parts_split_an_error_along_and_across_the_ray():
    rng = np.random.default_rng(4)
    centre = np.array([0.1, -0.2, 0.3])
    pred = rng.normal(0, 5, (50, 3)) + [0, 0, 20]
    err = rng.normal(0, 1, (50, 3))
    radial, lateral = ray_parts(err, pred, centre)
    u = (pred - centre) / np.linalg.norm(pred - centre, axis=1, keepdims=True)
    np.testing.assert_allclose(radial, (err * u).sum(1))
    np.testing.assert_allclose(radial**2 + (lateral**2).sum(1), (err**2).sum(1))  # an orthonormal split
    along_only = ray_parts(3.0 * u, pred, centre)
    np.testing.assert_allclose(along_only[0], 3.0)
    np.testing.assert_allclose(along_only[1], 0.0, atol=1e-12)


def test_calibrate_ray_measures_the_bearing_apart_from_the_range():
    rng = np.random.default_rng(5)
    centre = np.array([-0.09, 0.2, -0.1])
    target, pred = _image_only(rng, 20_000, centre, radial=1.5, lateral=0.06)
    ray = calibrate_ray(pred, target, centre)
    assert ray.centre_m == tuple(centre)
    np.testing.assert_allclose(ray.radial_m[2:], 1.5, rtol=0.05)  # the 20-30 and 30+ m bins
    np.testing.assert_allclose(ray.lateral_m[2:], 0.06, rtol=0.05)
    assert ray.radial_m[0] == pytest.approx(1.5, rel=0.05)  # the 0-10 m bin holds none: the pooled value
    assert calibrate_ray(pred[:19], target[:19], centre) is None  # too few to say
    table = calibrate_sigma(pred, target, np.ones(len(pred), bool), np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match="no sigma along the ray"):
        table.ray_cov(pred[:2])
    table = dataclasses.replace(table, ray=ray)
    cov = table.ray_cov(pred[:100])
    u = (pred[:100] - centre) / np.linalg.norm(pred[:100] - centre, axis=1, keepdims=True)
    along = np.einsum("ni,nij,nj->n", u, cov, u)
    b = np.clip(np.searchsorted(RANGE_EDGES_M, np.linalg.norm(pred[:100], axis=1), side="right") - 1, 0, 3)
    np.testing.assert_allclose(along, np.asarray(ray.radial_m)[b] ** 2)
    np.testing.assert_allclose(np.trace(cov, axis1=1, axis2=2), along + 2 * np.asarray(ray.lateral_m)[b] ** 2)
    scaled = table.ray_cov(pred[:100], np.linspace(0.5, 3.0, 100))  # each view's own sigma along its ray
    np.testing.assert_allclose(
        np.einsum("ni,nij,nj->n", u, scaled, u), along * np.linspace(0.5, 3.0, 100) ** 2
    )
    np.testing.assert_allclose(
        scaled - np.einsum("n,ni,nj->nij", np.einsum("ni,nij,nj->n", u, scaled, u), u, u),
        cov - np.einsum("n,ni,nj->nij", along, u, u),
        atol=1e-12,
    )  # across: unchanged
    # a table with the ray round-trips; one written before it reads without it; a broken ray is refused
    d = json.loads(json.dumps(table.to_dict(), allow_nan=False))
    assert SigmaTable.from_dict(d, "x.json") == table
    del d["ray"]
    assert SigmaTable.from_dict(d, "x.json").ray is None
    d["ray"] = {"centre_m": [0, 0, 0], "radial_m": [1, 1, 1, 1], "lateral_m": [0.1, 0.0, 0.1, 0.1]}
    with pytest.raises(ValueError, match="x.json: ray: expected"):
        SigmaTable.from_dict(d, "x.json")
