"""What every flight of a run computes identically, kept once per process: pixel rays and LiDAR beams.

A flight's random parts (scene, sky, trajectory, noise bank) come from its own seed; its rig does not. Every
flight of a run unprojects the same raw pixels through the same lenses and fires the same beams for frame
``k`` of each LiDAR (frame indices restart at 0 in every flight). :class:`SetupCache` computes those with the
very functions a cache-less flight calls, so a flight's files are byte-identical with or without it, and hands
the arrays out read-only (a flight that wrote into one would corrupt the next).

Pixel rays are a few MB per camera. Beams are ~1 MB per frame pair (Avia + Mid-360, float64), so they are kept
up to ``beam_budget_bytes`` (first come, never evicted: flights read frames in the same order, and an LRU
smaller than one flight would miss every time); frames past the budget are computed per flight.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from prinet.data.calib import CameraCalib
from prinet.data.sim.render import PixelRays, pixel_rays
from prinet.data.sim.sensors import LidarConfig, beam_directions
from prinet.geometry.lidar import ScanPattern

# A 6 s flight of the default Avia + Mid-360 fires 2 x 60 frames (63 MB); longer flights keep their first frames.
BEAM_BUDGET_BYTES = 96 * 2**20


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class SetupCache:
    """Per-process store of the rig's deterministic arrays, keyed by their config (one per worker)."""

    def __init__(self, beam_budget_bytes: int = BEAM_BUDGET_BYTES):
        if beam_budget_bytes < 0:
            raise ValueError(f"SetupCache.beam_budget_bytes: expected >= 0, found {beam_budget_bytes}")
        self.beam_budget_bytes = int(beam_budget_bytes)
        self.beam_bytes = 0
        self._rays: dict[tuple, PixelRays] = {}
        self._beams: dict[tuple[LidarConfig, int], np.ndarray] = {}
        self._patterns: dict[LidarConfig, ScanPattern] = {}

    def pixel_rays(self, calib: CameraCalib) -> PixelRays:
        """:func:`~prinet.data.sim.render.pixel_rays` of ``calib``, computed on first use."""
        key = (calib.camera, calib.cam_from_lidar.tobytes())  # MeiCamera is a frozen dataclass of numbers
        if key not in self._rays:
            rays = pixel_rays(calib)
            for a in (rays.valid, rays.off_axis, *(x for chunk in rays.chunks for x in chunk)):
                _frozen(a)
            self._rays[key] = rays
        return self._rays[key]

    def beams(self, cfg: LidarConfig) -> Callable[[int], np.ndarray]:
        """``frame_index -> beam directions in L`` of LiDAR ``cfg`` (``(N, 3)``, read-only when cached)."""
        if cfg not in self._patterns:
            self._patterns[cfg] = cfg.scan_pattern()
        pattern = self._patterns[cfg]

        def directions(frame_index: int) -> np.ndarray:
            key = (cfg, int(frame_index))
            hit = self._beams.get(key)
            if hit is not None:
                return hit
            dirs = beam_directions(cfg, pattern, frame_index)
            if self.beam_bytes + dirs.nbytes <= self.beam_budget_bytes:
                self._beams[key] = _frozen(dirs)
                self.beam_bytes += dirs.nbytes
            return dirs

        return directions


__all__ = ["BEAM_BUDGET_BYTES", "SetupCache"]
