"""What the tracker answers at query times, and the checks its inputs pass at the boundary."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FRAME = "frame"  # a query time equal (within FRAME_TOL_S) to an accepted estimate's time
TRACK = "track"  # between two accepted estimates of one track
EXTRAPOLATED = "extrapolated"  # before the first / after the last estimate of its track, or across a long gap
NONE = "none"  # no accepted estimate to answer from (position and sigma NaN)
SOURCES = (FRAME, TRACK, EXTRAPOLATED, NONE)
FRAME_TOL_S = 1e-6
_SOURCE_DTYPE = "<U12"


@dataclass
class TrackAnswer:
    """Positions at query times, with their uncertainty and where they came from.

    ``sigma`` is the per-axis std of the answer (the square root of the state covariance's position
    diagonal). ``gap_s`` is the time to the nearest accepted estimate (the causal answers of
    :func:`~prinet.track.forward.filter_forward` and :class:`~prinet.track.forward.OnlineTracker`: to the
    latest one; inf when none). ``track_id`` is -1 where ``source`` is ``"none"``. Per input estimate, in
    the caller's order: ``rejected`` (gated out as an outlier, or its track discarded) and
    ``estimate_track_id`` (-1 where rejected).

    Shapes: position (N, 3) m, sigma (N, 3) m, source (N,) str, track_id (N,) int64, gap_s (N,) s;
    rejected (M,) bool, estimate_track_id (M,) int64.
    """

    position: np.ndarray
    sigma: np.ndarray
    source: np.ndarray
    track_id: np.ndarray
    gap_s: np.ndarray
    rejected: np.ndarray
    estimate_track_id: np.ndarray


def empty_answer(n: int, m: int) -> TrackAnswer:
    """``n`` answers of source "none" (NaN position and sigma) for ``m`` estimates (none accepted)."""
    return TrackAnswer(
        position=np.full((n, 3), np.nan),
        sigma=np.full((n, 3), np.nan),
        source=np.full(n, NONE, _SOURCE_DTYPE),
        track_id=np.full(n, -1, np.int64),
        gap_s=np.full(n, np.inf),
        rejected=np.ones(m, bool),
        estimate_track_id=np.full(m, -1, np.int64),
    )


def source_array(n: int) -> np.ndarray:
    """An (n,) source array, every entry "none" until set."""
    return np.full(n, NONE, _SOURCE_DTYPE)


def check_times(where: str, name: str, t) -> np.ndarray:
    """``t`` as a finite float64 (N,) array, or a one-line ValueError naming ``where`` and ``name``."""
    arr = np.asarray(t, np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{where}: {name}: expected shape (N,), found {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{where}: {name}: expected finite times, found {_first_bad(arr)}")
    return arr


def check_estimates(where: str, t, pos, sigma) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated float64 copies of per-frame estimates (any time order).

    Shapes: t (M,), pos (M, 3) m, sigma (M, 3) m (finite, > 0) -> the same.
    """
    t = check_times(where, "t", t)
    m = t.shape[0]
    out = [t]
    for name, value in (("pos", pos), ("sigma", sigma)):
        arr = np.asarray(value, np.float64)
        if arr.shape != (m, 3):
            raise ValueError(f"{where}: {name}: expected shape ({m}, 3) (M = len(t)), found {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{where}: {name}: expected finite values, found {_first_bad(arr)}")
        out.append(arr)
    if (out[2] <= 0).any():
        row = int(np.argwhere(out[2] <= 0)[0, 0])
        raise ValueError(f"{where}: sigma: expected > 0, found {out[2][row].tolist()} at row {row}")
    return out[0], out[1], out[2]


def _first_bad(arr: np.ndarray) -> str:
    idx = np.argwhere(~np.isfinite(arr))[0]
    return f"{arr[tuple(idx)]} at index {tuple(int(i) for i in idx)}"
