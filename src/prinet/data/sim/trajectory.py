"""Smooth random flights: waypoints inside a cone above the ground station, flown at drawn speeds, smoothed.

The drone flies legs between random waypoints (each leg at a speed drawn from ``speed_mps``, sometimes
pausing to hover), staying within ``range_m`` of the LiDAR origin and within ``max_zenith_deg`` of the
zenith (where the upward-looking Avia and cameras see it). The piecewise-linear path is smoothed with a
Gaussian of ``smoothing_s`` so velocity and acceleration are continuous and bounded (about speed /
smoothing_s), then interpolated by a cubic spline, so positions, velocities and accelerations can be
evaluated at any time (each LiDAR point has its own time). Attitude: the body z axis follows the thrust
(acceleration plus gravity), the heading follows the leg directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

GRAVITY = 9.81
_GRID_HZ = 20.0


@dataclass(frozen=True)
class TrajectoryConfig:
    """Where and how fast drones fly (metres, seconds, degrees)."""

    range_m: tuple[float, float] = (5.0, 60.0)
    max_zenith_deg: float = 40.0
    speed_mps: tuple[float, float] = (1.0, 8.0)
    leg_m: tuple[float, float] = (5.0, 30.0)
    hover_probability: float = 0.15
    hover_s: tuple[float, float] = (1.0, 4.0)
    smoothing_s: float = 1.5
    min_altitude_m: float = 3.0

    def __post_init__(self) -> None:
        lo, hi = self.range_m
        if not 0 < lo < hi:
            raise ValueError(f"TrajectoryConfig.range_m: expected 0 < min < max, found {self.range_m}")
        if not 0 < self.max_zenith_deg < 90:
            raise ValueError(
                f"TrajectoryConfig.max_zenith_deg: expected (0, 90), found {self.max_zenith_deg}"
            )
        if not 0 < self.speed_mps[0] <= self.speed_mps[1]:
            raise ValueError(f"TrajectoryConfig.speed_mps: expected 0 < min <= max, found {self.speed_mps}")
        if not 0 < self.leg_m[0] <= self.leg_m[1]:
            raise ValueError(f"TrajectoryConfig.leg_m: expected 0 < min <= max, found {self.leg_m}")


def _in_region(p: np.ndarray, cfg: TrajectoryConfig) -> bool:
    r = float(np.linalg.norm(p))
    cos_zen = p[2] / r if r > 0 else -1.0
    return (
        cfg.range_m[0] <= r <= cfg.range_m[1]
        and cos_zen >= np.cos(np.radians(cfg.max_zenith_deg))
        and p[2] >= cfg.min_altitude_m
    )


def _random_point(cfg: TrajectoryConfig, rng: np.random.Generator) -> np.ndarray:
    for _ in range(1000):
        r = rng.uniform(*cfg.range_m)
        cos_zen = rng.uniform(np.cos(np.radians(cfg.max_zenith_deg)), 1.0)  # uniform over the cap
        az = rng.uniform(0, 2 * np.pi)
        sin_zen = np.sqrt(1 - cos_zen**2)
        p = r * np.array([sin_zen * np.cos(az), sin_zen * np.sin(az), cos_zen])
        if _in_region(p, cfg):
            return p
    raise ValueError(
        f"TrajectoryConfig: no point satisfies range_m={cfg.range_m} and min_altitude_m={cfg.min_altitude_m}"
    )


class Trajectory:
    """Position, velocity, acceleration and attitude of the drone at any time (s, ROS time).

    Shapes: position/velocity/acceleration: t (...) -> (..., 3) in L; attitude: t (...) -> (..., 3, 3)
    world_from_body rotations.
    """

    def __init__(self, t0: float, t_rel: np.ndarray, pos: np.ndarray, yaw: np.ndarray):
        self.t0 = float(t0)
        self.t_end = self.t0 + float(t_rel[-1])
        self._pos = CubicSpline(t_rel, pos, axis=0)
        self._vel = self._pos.derivative(1)
        self._acc = self._pos.derivative(2)
        self._yaw = CubicSpline(t_rel, yaw)
        self.max_speed = float(np.max(np.linalg.norm(self._vel(t_rel), axis=1))) if len(t_rel) > 1 else 0.0

    @classmethod
    def hover(cls, position, yaw: float, t0: float, duration_s: float) -> Trajectory:
        """A drone holding still at ``position`` (m, L) with heading ``yaw`` (rad)."""
        t_rel = np.array([0.0, duration_s / 2, duration_s])
        pos = np.repeat(np.asarray(position, np.float64).reshape(1, 3), 3, axis=0)
        return cls(t0, t_rel, pos, np.full(3, float(yaw)))

    @classmethod
    def linear(cls, start, velocity, yaw: float, t0: float, duration_s: float) -> Trajectory:
        """Constant velocity (m/s) from ``start`` (for tests of motion during a scan)."""
        t_rel = np.linspace(0.0, duration_s, 5)
        pos = np.asarray(start, np.float64) + t_rel[:, None] * np.asarray(velocity, np.float64)
        return cls(t0, t_rel, pos, np.full(5, float(yaw)))

    @classmethod
    def generate(
        cls, cfg: TrajectoryConfig, t0: float, duration_s: float, rng: np.random.Generator
    ) -> Trajectory:
        """A random flight of ``duration_s`` seconds starting at ``t0`` (see the module docstring)."""
        # fly past both ends so the smoothing has no edge effects (a whole number of grid steps)
        margin = np.ceil(3.0 * cfg.smoothing_s * _GRID_HZ) / _GRID_HZ
        total = duration_s + 2 * margin
        knots_t, knots_p, knots_yaw = [0.0], [_random_point(cfg, rng)], [rng.uniform(-np.pi, np.pi)]
        while knots_t[-1] < total:
            p = knots_p[-1]
            if rng.random() < cfg.hover_probability:
                knots_t.append(knots_t[-1] + rng.uniform(*cfg.hover_s))
                knots_p.append(p.copy())
                knots_yaw.append(knots_yaw[-1])
                continue
            q = None
            for _ in range(50):
                step = rng.normal(size=3)
                step *= rng.uniform(*cfg.leg_m) / np.linalg.norm(step)
                if _in_region(p + step, cfg):
                    q = p + step
                    break
            if q is None:  # boxed in: head for a fresh point of the region
                target = _random_point(cfg, rng)
                step = target - p
                q = p + step * min(1.0, cfg.leg_m[1] / max(np.linalg.norm(step), 1e-9))
            dist = float(np.linalg.norm(q - p))
            knots_t.append(knots_t[-1] + dist / rng.uniform(*cfg.speed_mps))
            knots_p.append(q)
            heading = np.arctan2(q[1] - p[1], q[0] - p[0])
            knots_yaw.append(heading + rng.normal(0.0, 0.3))
        knots_t_arr = np.array(knots_t)
        grid = np.arange(0.0, knots_t_arr[-1], 1.0 / _GRID_HZ)
        path = np.stack([np.interp(grid, knots_t_arr, np.array(knots_p)[:, k]) for k in range(3)], axis=1)
        yaw = np.interp(grid, knots_t_arr, np.unwrap(np.array(knots_yaw)))
        sigma = cfg.smoothing_s * _GRID_HZ
        path = gaussian_filter1d(path, sigma, axis=0, mode="nearest")
        yaw = gaussian_filter1d(yaw, sigma, mode="nearest")
        keep = (grid >= margin - 1e-9) & (grid <= margin + duration_s + 1.0)
        return cls(t0, grid[keep] - margin, path[keep], yaw[keep])

    def _rel(self, t) -> np.ndarray:
        return np.asarray(t, np.float64) - self.t0

    def position(self, t) -> np.ndarray:
        return self._pos(self._rel(t))

    def velocity(self, t) -> np.ndarray:
        return self._vel(self._rel(t))

    def acceleration(self, t) -> np.ndarray:
        return self._acc(self._rel(t))

    def attitude(self, t) -> np.ndarray:
        """world_from_body rotations: z along thrust (acceleration + g), x towards the heading."""
        rel = self._rel(t)
        thrust = self._acc(rel) + np.array([0.0, 0.0, GRAVITY])
        z_b = thrust / np.linalg.norm(thrust, axis=-1, keepdims=True)
        yaw = self._yaw(rel)
        heading = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=-1)
        y_b = np.cross(z_b, heading)
        y_b /= np.linalg.norm(y_b, axis=-1, keepdims=True)
        x_b = np.cross(y_b, z_b)
        return np.stack([x_b, y_b, z_b], axis=-1)  # columns are the body axes in L

    def prism(self, t, prism_body: np.ndarray) -> np.ndarray:
        """Position of a body-fixed point (the GT prism) in L. Shapes: t (...) -> (..., 3)."""
        rot = self.attitude(t)
        return self.position(t) + np.einsum("...ij,j->...i", rot, prism_body)
