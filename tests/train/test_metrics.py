"""Metrics against numbers worked out by hand."""

import math

import numpy as np
import pytest

from prinet.train.metrics import (
    euclidean_errors,
    localization_metrics,
    mean_std,
    range_bins,
    rmse_3d,
    rmse_per_axis,
)

# Errors per sample (pred - target): (3, 0, 0), (0, 4, 0), (0, 0, 12), (1, 2, 2)
TARGET = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 15.0], [3.0, 4.0, 0.0], [0.0, 0.0, 50.0]])
PRED = TARGET + np.array([[3.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 12.0], [1.0, 2.0, 2.0]])


def test_rmse_per_axis_and_3d():
    # x: sqrt((9 + 0 + 0 + 1) / 4) = sqrt(2.5); y: sqrt((16 + 4) / 4) = sqrt(5); z: sqrt((144 + 4) / 4) = sqrt(37)
    np.testing.assert_allclose(rmse_per_axis(PRED, TARGET), [math.sqrt(2.5), math.sqrt(5.0), math.sqrt(37.0)])
    # 3D: sqrt((9 + 16 + 144 + 9) / 4) = sqrt(44.5)
    assert rmse_3d(PRED, TARGET) == pytest.approx(math.sqrt(44.5))
    np.testing.assert_allclose(euclidean_errors(PRED, TARGET), [3.0, 4.0, 12.0, 3.0])


def test_localization_metrics_summary():
    m = localization_metrics(PRED, TARGET)
    assert m["count"] == 4
    assert m["rmse_m"]["z"] == pytest.approx(math.sqrt(37.0))
    assert m["rmse_mean_m"] == pytest.approx((math.sqrt(2.5) + math.sqrt(5.0) + math.sqrt(37.0)) / 3)
    assert m["error_median_m"] == pytest.approx(3.5)  # sorted errors 3, 3, 4, 12
    # numpy's linear percentile: position 0.95 * 3 = 2.85 between 4 and 12 -> 4 + 0.85 * 8 = 10.8
    assert m["error_p95_m"] == pytest.approx(10.8)
    assert m["error_mean_m"] == pytest.approx(5.5)


def test_range_bins_split_by_true_range():
    # true ranges: 5, 15, 5 (|(3,4,0)|), 50
    bins = range_bins(PRED, TARGET, (0.0, 10.0, 20.0, 40.0, math.inf))
    assert [b["count"] for b in bins] == [2, 1, 0, 1]
    first = bins[0]  # samples 0 and 2: errors (3,0,0) and (0,0,12)
    assert first["rmse_m"]["x"] == pytest.approx(math.sqrt(4.5)) and first["rmse_m"]["z"] == pytest.approx(
        math.sqrt(72.0)
    )
    assert first["rmse_3d_m"] == pytest.approx(math.sqrt((9 + 144) / 2))
    assert bins[2]["rmse_m"] is None and bins[2]["rmse_mean_m"] is None  # empty bin: no NaN in JSON
    assert bins[3]["hi_m"] is None and bins[3]["rmse_3d_m"] == pytest.approx(3.0)


def test_bad_shapes_and_edges_are_errors():
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        rmse_per_axis(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="increasing edges"):
        range_bins(PRED, TARGET, (0.0, 10.0, 5.0))
    with pytest.raises(ValueError, match="no samples"):
        localization_metrics(np.zeros((0, 3)), np.zeros((0, 3)))


def test_mean_std_uses_sample_std():
    s = mean_std([1.0, 2.0, 3.0, 4.0])
    assert s["mean"] == 2.5 and s["std"] == pytest.approx(math.sqrt(5.0 / 3.0)) and s["n"] == 4
    assert mean_std([7.0]) == {"mean": 7.0, "std": 0.0, "n": 1}
