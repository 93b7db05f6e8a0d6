"""Slow, obviously correct ray casting: march along each ray in small steps with an exact inside test,
then bisect the first outside -> inside step. Only for checking prinet.data.sim.raycast."""

from __future__ import annotations

import numpy as np

from prinet.data.sim.raycast import BOX, CYLINDER, ELLIPSOID


def inside(kind: int, q: np.ndarray, size: np.ndarray) -> np.ndarray:
    """Whether part-frame points q (..., 3) lie in the solid."""
    if kind == BOX:
        return np.all(np.abs(q) <= size, axis=-1)
    if kind == ELLIPSOID:
        return ((q / size) ** 2).sum(axis=-1) <= 1.0
    assert kind == CYLINDER
    return (np.hypot(q[..., 0], q[..., 1]) <= size[0]) & (np.abs(q[..., 2]) <= size[2])


def first_hit(prims, origin: np.ndarray, d: np.ndarray, t_end: float = 40.0, step: float = 2e-3):
    """(t, part) of the first entry of one ray into any primitive; (inf, -1) if none."""
    best, best_part = np.inf, -1
    ts = np.arange(0.0, t_end, step)
    for p in range(len(prims)):
        c, rot, size, kind = prims.center[p], prims.rot[p], prims.size[p], int(prims.kind[p])
        q = (origin + ts[:, None] * d - c) @ rot  # samples in the part frame
        ins = inside(kind, q, size)
        if ins[0]:
            continue  # starts inside: no entry
        idx = np.flatnonzero(ins)
        if idx.size == 0:
            continue
        lo, hi = ts[idx[0] - 1], ts[idx[0]]
        for _ in range(60):
            mid = (lo + hi) / 2
            if inside(kind, (origin + mid * d - c) @ rot, size):
                hi = mid
            else:
                lo = mid
        if hi < best:
            best, best_part = hi, p
    return best, best_part
