"""Nearest-timestamp association of modality streams (the paper's "paired by nearest timestamps").

For every reference time (a ground-truth stamp, or a LiDAR frame stamp when labels are withheld) each
modality contributes its nearest frame if that lies within the gate (default 50 ms; MMAUD's median gaps are
about 17–20 ms). A reference time is kept when every *required* modality found a frame; optional modalities
are attached when found. Frames may be shared by neighbouring reference times (a 10 Hz LiDAR serves two
20 Hz labels), as nearest-neighbour pairing implies. Vectorised with ``np.searchsorted``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PairingConfig:
    """How samples are formed: the gate, the reference stream and the modalities a sample must have.

    ``reference: null`` means ground truth when the sequence has labels, else the first required LiDAR.
    """

    gate_ms: float = 50.0
    reference: str | None = None
    required: tuple[str, ...] = ("Image", "livox_avia")

    def __post_init__(self) -> None:
        if not self.gate_ms > 0:
            raise ValueError(f"PairingConfig.gate_ms: expected a positive gate in ms, found {self.gate_ms}")


def nearest_within(ref_t: np.ndarray, t: np.ndarray, gate_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest element of ``t`` to each reference time, or -1 when none is within ``gate_s``.

    ``t`` need not be sorted; ties go to the earlier time. ``dt = t[index] - ref_t`` (NaN where index is -1).

    Shapes: ref_t (M,), t (N,) -> index (M,) int64, dt (M,) float64.
    """
    ref_t = np.asarray(ref_t, np.float64)
    t = np.asarray(t, np.float64)
    if ref_t.ndim != 1 or t.ndim != 1:
        raise ValueError(f"nearest_within: expected 1-D time arrays, found {ref_t.shape} and {t.shape}")
    index = np.full(ref_t.shape, -1, np.int64)
    dt = np.full(ref_t.shape, np.nan)
    if t.size == 0 or ref_t.size == 0:
        return index, dt
    order = np.argsort(t, kind="stable")
    t_sorted = t[order]
    right = np.clip(np.searchsorted(t_sorted, ref_t, side="left"), 0, t.size - 1)
    left = np.clip(right - 1, 0, t.size - 1)
    d_left = np.abs(t_sorted[left] - ref_t)
    d_right = np.abs(t_sorted[right] - ref_t)
    best = np.where(d_left <= d_right, left, right)
    best_dt = t_sorted[best] - ref_t
    ok = np.abs(best_dt) <= gate_s
    index[ok] = order[best[ok]]
    dt[ok] = best_dt[ok]
    return index, dt


@dataclass(frozen=True)
class Pairing:
    """Result of :func:`pair_timestamps` for one sequence.

    ``index[m][i]`` is the frame of modality ``m`` paired to reference time ``ref_t[i]`` (-1: none within the
    gate); ``keep[i]`` says whether every required modality was found. ``dropped[m]`` counts the reference
    times lost because required modality ``m`` had no frame within the gate (a time missing two modalities
    counts for both); ``n_dropped`` counts each lost time once.

    Shapes: ref_t (M,), keep (M,) bool, index[m] (M,) int64, dt_s[m] (M,) float64.
    """

    reference: str
    gate_ms: float
    required: tuple[str, ...]
    ref_t: np.ndarray
    keep: np.ndarray
    index: Mapping[str, np.ndarray]
    dt_s: Mapping[str, np.ndarray]

    @property
    def n_reference(self) -> int:
        return int(self.ref_t.size)

    @property
    def n_paired(self) -> int:
        return int(self.keep.sum())

    @property
    def n_dropped(self) -> int:
        return self.n_reference - self.n_paired

    @property
    def dropped(self) -> dict[str, int]:
        return {m: int((self.index[m] < 0).sum()) for m in self.required}

    @property
    def matched(self) -> dict[str, int]:
        """Reference times that found a frame of each modality (required or not)."""
        return {m: int((idx >= 0).sum()) for m, idx in self.index.items()}

    def summary(self) -> dict:
        """JSON-ready figures: reference, gate, counts, yield, drops by modality, median |dt| in ms."""
        med = {
            m: (float(np.nanmedian(np.abs(d)) * 1e3) if np.any(np.isfinite(d)) else None)
            for m, d in self.dt_s.items()
        }
        return {
            "reference": self.reference,
            "gate_ms": self.gate_ms,
            "n_reference": self.n_reference,
            "n_paired": self.n_paired,
            "yield": (self.n_paired / self.n_reference) if self.n_reference else 0.0,
            "dropped": self.dropped,
            "matched": self.matched,
            "median_abs_dt_ms": med,
        }


def pair_timestamps(
    times: Mapping[str, np.ndarray],
    reference: str,
    required: Sequence[str],
    gate_ms: float = 50.0,
    ref_t: np.ndarray | None = None,
) -> Pairing:
    """Pair every modality in ``times`` to the reference stream.

    ``times[m]`` holds the frame times (s) of modality ``m``; the reference times are ``times[reference]``
    unless ``ref_t`` is given (e.g. the timestamps of a submission template). The reference modality itself
    pairs to its own frames at dt = 0. ``required`` must name modalities present in ``times``.
    """
    if not gate_ms > 0:
        raise ValueError(f"pair_timestamps: gate_ms must be positive, found {gate_ms}")
    missing = [m for m in (*required, *([] if ref_t is not None else [reference])) if m not in times]
    if missing:
        raise ValueError(
            f"pair_timestamps: no timestamps for modality {missing[0]!r} (have: {', '.join(times) or 'none'})"
        )
    ref = np.asarray(times[reference] if ref_t is None else ref_t, np.float64)
    gate_s = gate_ms * 1e-3
    index, dt = {}, {}
    for m, t in times.items():
        index[m], dt[m] = nearest_within(ref, t, gate_s)
    keep = np.ones(ref.shape, bool)
    for m in required:
        keep &= index[m] >= 0
    return Pairing(
        reference=reference,
        gate_ms=float(gate_ms),
        required=tuple(required),
        ref_t=ref,
        keep=keep,
        index=index,
        dt_s=dt,
    )
