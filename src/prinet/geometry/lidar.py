"""LiDAR geometry: spherical <-> Cartesian (eq. (4)), time of flight (eq. (5)), and scan patterns.

A scan pattern is a deterministic generator of unit beam directions per frame, in the sensor's own
frame. Its mounting in the LiDAR/world frame is a pose ``lidar_from_<sensor>`` held by whoever uses it
(the simulator's config). Patterns modelled:

- :class:`LivoxAvia`: two Risley prisms turning at incommensurate rates trace a non-repetitive rosette
  about the boresight (sensor +x, Livox's convention) over 70.4 deg x 77.2 deg; 6 lasers; 240 000 pts/s,
  so 24 000 points per 10 Hz frame, and the covered fraction of the field grows with integration time.
- :class:`LivoxMid360`: 360 deg of azimuth about sensor +z, elevation -7..52 deg, non-repetitive
  (a nodding beam whose period is incommensurate with the spin); 200 000 pts/s -> 20 000 per frame.
- :class:`SpinningLidar`: a classic N-ring rotating LiDAR (repeats every frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

SPEED_OF_LIGHT = 299_792_458.0  # m/s


def spherical_to_cartesian(r: ArrayLike, azimuth: ArrayLike, elevation: ArrayLike) -> np.ndarray:
    """Equation (4): range r (m), azimuth theta and elevation phi (rad) -> points.

    ``x = r cos(phi) cos(theta)``, ``y = r cos(phi) sin(theta)``, ``z = r sin(phi)``.
    Shapes: broadcastable (...) each -> (..., 3) float64.
    """
    r, az, el = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (r, azimuth, elevation)))
    cos_el = np.cos(el)
    return np.stack([r * cos_el * np.cos(az), r * cos_el * np.sin(az), r * np.sin(el)], axis=-1)


def cartesian_to_spherical(pts: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of equation (4): points -> (range, azimuth in (-pi, pi], elevation in [-pi/2, pi/2]).

    Shapes: (..., 3) -> three (...) float64 arrays. The origin maps to (0, 0, 0).
    """
    p = np.asarray(pts, dtype=np.float64)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise ValueError(f"pts: expected shape (..., 3), found {p.shape}")
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    r = np.sqrt(x * x + y * y + z * z)
    return r, np.arctan2(y, x), np.arctan2(z, np.hypot(x, y))


def range_from_tof(dt_s: ArrayLike) -> np.ndarray:
    """Equation (5): ``r = c * dt / 2`` for a round-trip pulse time dt (s) -> range (m)."""
    return SPEED_OF_LIGHT * np.asarray(dt_s, dtype=np.float64) / 2.0


def tof_from_range(r_m: ArrayLike) -> np.ndarray:
    """Inverse of equation (5): range (m) -> round-trip time (s)."""
    return 2.0 * np.asarray(r_m, dtype=np.float64) / SPEED_OF_LIGHT


class ScanPattern(Protocol):
    """What the simulator needs of a LiDAR: beams per frame, frame rate, directions of one frame."""

    name: str
    rate_hz: float
    points_per_frame: int

    def directions(self, frame_index: int) -> np.ndarray:
        """Unit beam directions of frame ``frame_index`` in the sensor frame. Shapes: -> (N, 3)."""
        ...


def _frame_times(points_per_hz: float, n: int, frame_index: int) -> np.ndarray:
    if isinstance(frame_index, bool) or not isinstance(frame_index, (int, np.integer)) or frame_index < 0:
        raise ValueError(f"frame_index: expected a non-negative integer, found {frame_index!r}")
    return (int(frame_index) * n + np.arange(n, dtype=np.float64)) / points_per_hz


def _seed_phases(seed: int, n: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, 2.0 * np.pi, size=n)


def _cos_sin(angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of angles (rad): reduced modulo 2 pi in float64, evaluated with NumPy's float32 SIMD
    kernels (about 50x faster than float64 here; ~1e-7 rad is far below any beam's divergence)."""
    a = (angle - (2.0 * np.pi) * np.floor(angle * (0.5 / np.pi))).astype(np.float32)  # np.mod is 10x slower
    return np.cos(a).astype(np.float64), np.sin(a).astype(np.float64)


def _unit_directions(azimuth: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """Eq. (4) with r = 1, on the fast trig path. Shapes: (N,), (N,) -> (N, 3)."""
    cos_az, sin_az = _cos_sin(azimuth)
    cos_el, sin_el = _cos_sin(elevation)
    return np.stack([cos_el * cos_az, cos_el * sin_az, sin_el], axis=-1)


@dataclass(frozen=True)
class LivoxAvia:
    """Livox Avia non-repetitive rosette (boresight +x); see the module docstring."""

    seed: int = 0
    fov_h_deg: float = 70.4
    fov_v_deg: float = 77.2
    points_per_frame: int = 24_000
    rate_hz: float = 10.0
    n_lasers: int = 6
    # Prism rates (Hz): incommensurate, so the rosette never closes and coverage keeps growing.
    prism1_hz: float = 97.3
    prism2_hz: float = -61.7 * math.sqrt(2.0)
    name: str = "livox_avia"

    def directions(self, frame_index: int) -> np.ndarray:
        t = _frame_times(self.points_per_frame * self.rate_hz, self.points_per_frame, frame_index)
        phase1, phase2, laser_phase = _seed_phases(self.seed, 3)
        laser = np.arange(self.points_per_frame) % self.n_lasers  # lasers fire in turn
        a1 = 2 * np.pi * self.prism1_hz * t + phase1 + 2 * np.pi * laser / self.n_lasers + laser_phase
        a2 = 2 * np.pi * self.prism2_hz * t + phase2
        # Each prism deflects by half the field: their sum sweeps the disc (a rosette), scaled per axis.
        (c1, s1), (c2, s2) = _cos_sin(a1), _cos_sin(a2)
        az = math.radians(self.fov_h_deg / 2) * 0.5 * (c1 + c2)
        el = math.radians(self.fov_v_deg / 2) * 0.5 * (s1 + s2)
        return _unit_directions(az, el)


@dataclass(frozen=True)
class LivoxMid360:
    """Livox Mid-360: 360 deg about +z, elevation -7..52 deg, non-repetitive; see the module docstring."""

    seed: int = 0
    elev_min_deg: float = -7.0
    elev_max_deg: float = 52.0
    points_per_frame: int = 20_000
    rate_hz: float = 10.0
    spin_hz: float = 10.0 * math.pi / 3.0  # not a multiple of the frame rate: frames differ
    nod_hz: float = 1370.0 * math.sqrt(3.0) / 2.0  # incommensurate with the spin
    name: str = "lidar_360"

    def directions(self, frame_index: int) -> np.ndarray:
        t = _frame_times(self.points_per_frame * self.rate_hz, self.points_per_frame, frame_index)
        spin_phase, nod_phase = _seed_phases(self.seed, 2)
        az = 2 * np.pi * self.spin_hz * t + spin_phase
        # Triangle-wave nod: uniform dwell across elevation.
        s = (self.nod_hz * t + nod_phase / (2 * np.pi)) % 1.0
        tri = 1.0 - np.abs(2.0 * s - 1.0)
        el = np.radians(self.elev_min_deg + (self.elev_max_deg - self.elev_min_deg) * tri)
        return _unit_directions(az, el)


@dataclass(frozen=True)
class SpinningLidar:
    """A classic rotating LiDAR: ``n_beams`` rings over [elev_min, elev_max], ``n_azimuth`` steps per turn."""

    n_beams: int = 32
    n_azimuth: int = 1024
    elev_min_deg: float = -15.0
    elev_max_deg: float = 15.0
    rate_hz: float = 10.0
    seed: int = 0
    name: str = "spinning"

    def __post_init__(self) -> None:
        if self.n_beams < 1 or self.n_azimuth < 1:
            raise ValueError(
                f"SpinningLidar: n_beams and n_azimuth must be >= 1, found {self.n_beams}, {self.n_azimuth}"
            )

    @property
    def points_per_frame(self) -> int:
        return self.n_beams * self.n_azimuth

    def directions(self, frame_index: int) -> np.ndarray:
        _frame_times(1.0, 0, frame_index)  # validates the index; the pattern repeats every turn
        offset = _seed_phases(self.seed, 1)[0] / self.n_azimuth
        az = 2 * np.pi * (np.arange(self.n_azimuth) + offset) / self.n_azimuth
        el = np.radians(np.linspace(self.elev_min_deg, self.elev_max_deg, self.n_beams))
        az_g, el_g = np.meshgrid(az, el)  # (n_beams, n_azimuth)
        return spherical_to_cartesian(1.0, np.angle(np.exp(1j * az_g)), el_g).reshape(-1, 3)


SCAN_PATTERNS = {"livox_avia": LivoxAvia, "lidar_360": LivoxMid360, "spinning": SpinningLidar}
