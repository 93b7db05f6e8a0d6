"""Evaluation carries the geometric floor: both baselines on the run's test samples, under the same LiDAR
signal loss as the network, with fallbacks counted, and the no-point samples reported apart."""

import numpy as np
import pytest

from prinet.preprocess.cache import Cache
from prinet.preprocess.dataset import CacheDataset, NoiseConfig
from prinet.train import evaluate_run
from prinet.train.baselines import fit_baselines, predict_baselines
from prinet.train.data import part_indices
from prinet.train.records import read_run_record


def test_evaluation_reports_both_baselines_beside_the_model(tiny_run):
    result = evaluate_run(tiny_run)
    base = result.baselines
    count = result.metrics["count"]
    assert base["lidar_cluster"]["metrics"]["count"] == base["box_fit"]["metrics"]["count"] == count
    assert base["lidar_cluster"]["fallback_total"] == 0  # every synthetic view holds its 40 points
    assert result.no_points == {"count": 0}
    # the synthetic UAV is a 0.15 m blob of points: the cluster median finds it to a few centimetres
    assert base["lidar_cluster"]["metrics"]["rmse_mean_m"] < 0.1
    # the synthetic boxes are exact projections of a 1.2 m drone: log depth is exactly linear in log size
    assert base["box_fit"]["metrics"]["rmse_mean_m"] < 1e-3
    assert base["box_fit"]["params"]["log_depth_slope"] == pytest.approx(-1.0, abs=1e-4)
    assert result.rmse_mean_vs_floor == pytest.approx(
        result.metrics["rmse_mean_m"] / base["lidar_cluster"]["metrics"]["rmse_mean_m"]
    )
    assert len(base["lidar_cluster"]["metrics"]["range_bins"]) == len(result.metrics["range_bins"])


def test_total_signal_loss_falls_back_on_every_sample(tiny_run):
    result = evaluate_run(tiny_run, noise=NoiseConfig(mask_ratio=1.0))
    base, count = result.baselines, result.metrics["count"]
    assert base["lidar_cluster"]["fallbacks"] == {"no_points": count, "no_compact_cluster": 0}
    assert base["lidar_cluster"]["metrics"]["rmse_m"] == base["box_fit"]["metrics"]["rmse_m"]
    assert result.no_points["count"] == count
    assert result.no_points["model"]["rmse_m"] == result.metrics["rmse_m"]


def test_signal_loss_drops_the_same_points_for_every_consumer(tiny_run):
    """The geometric tensor, Batch.points / n_points and the LiDAR baseline all lose the same points."""
    record = read_run_record(tiny_run)
    cache = Cache(record.data.cache)
    split = record.split
    test = part_indices(cache, split, "test")
    noise = NoiseConfig(mask_ratio=0.5, seed=3)
    clean = CacheDataset(cache, test).__getitems__(list(range(len(test))))
    noisy = CacheDataset(cache, test, noise=noise).__getitems__(list(range(len(test))))
    n_clean, n_noisy = clean.n_points.numpy(), noisy.n_points.numpy()
    assert (n_noisy < n_clean).all() and (n_noisy > 0).any()
    for i in range(len(test)):  # the kept points are a subset of the clean ones, the padding is zero
        kept, orig = noisy.points[i, : n_noisy[i]].numpy(), clean.points[i, : n_clean[i]].numpy()
        assert all((orig == p).all(axis=1).any() for p in kept)
        assert not noisy.points[i, n_noisy[i] :].any()
    # the unsplatted depth (one pixel per point) loses pixels; the splatted ones may not (a radius that fills
    # the view from any hit, as the quick profile's, keeps every pixel while one point is left)
    measured = list(cache.channels).index("sparse_depth")
    assert (noisy.geo[:, measured] > 0).sum() < (clean.geo[:, measured] > 0).sum()
    pred = predict_baselines(fit_baselines(cache, part_indices(cache, split, "train")), cache, test, noise)
    np.testing.assert_array_equal(pred["n_points"], n_noisy)
