"""Localisation error metrics (pure functions on metre-valued arrays), as reported by ``prinet evaluate``.

The paper reports per-axis test RMSE (x, y, z in the LiDAR frame) and their mean; these functions add the
3D RMSE, the median and 95th percentile of the Euclidean error, and RMSE per range bin (range = distance
of the true position from the LiDAR origin).

Shapes: pred, target (N, 3) metres.
"""

from __future__ import annotations

import math

import numpy as np

AXES = ("x", "y", "z")
DEFAULT_RANGE_EDGES_M = (0.0, 10.0, 20.0, 30.0, 40.0, 60.0, math.inf)


def _check(pred: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred, target = np.asarray(pred, np.float64), np.asarray(target, np.float64)
    if pred.ndim != 2 or pred.shape[1] != 3 or pred.shape != target.shape:
        raise ValueError(
            f"metrics: expected pred and target of shape (N, 3), found {pred.shape} and {target.shape}"
        )
    return pred, target


def rmse_per_axis(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Root mean square error of each axis. Shapes: (N, 3), (N, 3) -> (3,); NaN when N = 0."""
    pred, target = _check(pred, target)
    if len(pred) == 0:
        return np.full(3, np.nan)
    return np.sqrt(np.mean((pred - target) ** 2, axis=0))


def rmse_3d(pred: np.ndarray, target: np.ndarray) -> float:
    """sqrt(mean ||pred - target||²): the RMSE of the Euclidean error (= the norm of the per-axis RMSEs)."""
    pred, target = _check(pred, target)
    if len(pred) == 0:
        return math.nan
    return float(np.sqrt(np.mean(np.sum((pred - target) ** 2, axis=1))))


def euclidean_errors(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """||pred - target|| per sample. Shapes: (N, 3), (N, 3) -> (N,)."""
    pred, target = _check(pred, target)
    return np.linalg.norm(pred - target, axis=1)


def range_masks(range_m: np.ndarray, edges_m: tuple[float, ...] = DEFAULT_RANGE_EDGES_M):
    """``({"lo_m", "hi_m", "count"}, mask)`` per bin ``[edges[i], edges[i+1])`` of the ranges ``range_m`` (N,)
    (``hi_m`` None for an infinite edge): the bins every per-range figure shares."""
    edges = np.asarray(edges_m, np.float64)
    if edges.ndim != 1 or len(edges) < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError(f"range bins: expected at least 2 increasing edges, found {list(edges_m)}")
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (range_m >= lo) & (range_m < hi)
        yield {"lo_m": float(lo), "hi_m": None if math.isinf(hi) else float(hi), "count": int(sel.sum())}, sel


def range_bins(
    pred: np.ndarray, target: np.ndarray, edges_m: tuple[float, ...] = DEFAULT_RANGE_EDGES_M
) -> list[dict]:
    """Per-axis and 3D RMSE of the samples whose true range lies in ``[edges[i], edges[i+1])``.

    Each bin: ``{"lo_m", "hi_m", "count", "rmse_m": {x, y, z}, "rmse_mean_m", "rmse_3d_m"}``; an empty bin
    has count 0 and ``None`` errors (JSON has no NaN).
    """
    pred, target = _check(pred, target)
    out = []
    for head, sel in range_masks(np.linalg.norm(target, axis=1), edges_m):
        per_axis = rmse_per_axis(pred[sel], target[sel])
        empty = not sel.any()
        out.append(
            head
            | {
                "rmse_m": None if empty else dict(zip(AXES, map(float, per_axis))),
                "rmse_mean_m": None if empty else float(per_axis.mean()),
                "rmse_3d_m": None if empty else rmse_3d(pred[sel], target[sel]),
            }
        )
    return out


def localization_metrics(
    pred: np.ndarray, target: np.ndarray, edges_m: tuple[float, ...] = DEFAULT_RANGE_EDGES_M
) -> dict:
    """Everything ``prinet evaluate`` reports for one set of predictions (JSON-ready, metres)."""
    pred, target = _check(pred, target)
    if len(pred) == 0:
        raise ValueError("metrics: no samples to evaluate (N = 0)")
    per_axis = rmse_per_axis(pred, target)
    err = euclidean_errors(pred, target)
    return {
        "count": int(len(pred)),
        "rmse_m": dict(zip(AXES, map(float, per_axis))),
        "rmse_mean_m": float(per_axis.mean()),
        "rmse_3d_m": rmse_3d(pred, target),
        "error_median_m": float(np.median(err)),
        "error_p95_m": float(np.percentile(err, 95)),
        "error_mean_m": float(err.mean()),
        "range_bins": range_bins(pred, target, edges_m),
    }


def mean_std(values: list[float]) -> dict:
    """``{"mean", "std", "n"}`` of fold results (sample std, ddof = 1; a single value has std 0)."""
    arr = np.asarray(values, np.float64)
    if arr.size == 0:
        raise ValueError("mean_std: no values")
    std = float(arr.std(ddof=1)) if arr.size > 1 else 0.0
    return {"mean": float(arr.mean()), "std": std, "n": int(arr.size)}
