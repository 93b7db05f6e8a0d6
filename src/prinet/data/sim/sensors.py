"""LiDAR and radar simulation: beams from the scan patterns cast against the scene and the moving drone.

LiDAR: each frame takes the pattern's ``points_per_frame`` directions (sensor frame), mounts them in L with
``lidar_from_sensor``, and gives each beam its own time (beams are fired in order over the frame period,
the frame stamped with its first beam, as Livox drivers do), so a moving drone is seen where it was when
each beam passed. A beam returns with probability ``(1 - dropout) / (1 + (r / r50)^k)``, where
``r50 = half_return_range_m * sqrt(reflectivity * fill)``: returns fall off with range and reflectivity,
and thin parts (arms) that fill only part of the beam footprint (``beam_divergence_deg``) return less.
Range noise is Gaussian. Output arrays keep one row per beam, in firing order, with zero rows for beams
that returned nothing, the release's zero padding.

Radar: a drone inside the field of view is detected with probability falling as RCS / r^4 and gives a few
noisy points; otherwise the frame is empty (shape ``(0,)``, as in the release); sparse clutter is added.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from prinet.data.sim import raycast
from prinet.data.sim.scene import Scene
from prinet.data.sim.trajectory import Trajectory
from prinet.data.sim.uav import DroneModel
from prinet.geometry import lidar as lidar_geom
from prinet.geometry.se3 import pose_from_rotvec

NONE, SCENE, DRONE = 0, 1, 2


@dataclass(frozen=True)
class LidarConfig:
    """One LiDAR: its folder name, scan pattern, mounting in L (``lidar_from_sensor``) and noise model."""

    name: str = "livox_avia"
    pattern: Literal["livox_avia", "lidar_360", "spinning"] = "livox_avia"
    translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotvec_rad: tuple[float, float, float] = (0.0, -math.pi / 2, 0.0)  # Avia boresight +x -> L's +z
    pattern_seed: int = 0
    range_noise_m: float = 0.02
    min_range_m: float = 1.0
    max_range_m: float = 450.0
    half_return_range_m: float = 300.0
    falloff_power: float = 4.0
    beam_divergence_deg: float = 0.28
    dropout: float = 0.01
    jitter_ms: float = 0.2

    @property
    def lidar_from_sensor(self) -> np.ndarray:
        return pose_from_rotvec(self.rotvec_rad, self.translation_m)

    def scan_pattern(self):
        return lidar_geom.SCAN_PATTERNS[self.pattern](seed=self.pattern_seed)


@dataclass(frozen=True)
class ScanResult:
    """One simulated LiDAR frame. Shapes: points (N, 3) float64 in L (zeros: no return), kind (N,) int8
    (0 none, 1 scene, 2 drone), t (N,) float64 beam times, part (N,) int64 (drone part for drone hits)."""

    points: np.ndarray
    kind: np.ndarray
    t: np.ndarray
    part: np.ndarray


def beam_directions(cfg: LidarConfig, pattern: lidar_geom.ScanPattern, frame_index: int) -> np.ndarray:
    """Unit directions in L of the beams of frame ``frame_index`` of ``pattern`` (``cfg.scan_pattern()``),
    mounted by ``cfg.lidar_from_sensor``. Shapes: -> (N, 3) float64, firing order."""
    return pattern.directions(frame_index) @ cfg.lidar_from_sensor[:3, :3].T


class LidarSim:
    """Simulates frames of one LiDAR against a scene and a drone flying a trajectory.

    ``beams``: ``frame_index -> beam_directions(...)`` when the caller keeps them across flights (a
    :class:`~prinet.data.sim.setup_cache.SetupCache`); computed per frame otherwise, with the same result.
    """

    def __init__(self, cfg: LidarConfig, scene: Scene, beams: Callable[[int], np.ndarray] | None = None):
        self.cfg = cfg
        self.pattern = cfg.scan_pattern()
        self._beams = beams or (lambda k: beam_directions(cfg, self.pattern, k))
        self.scene = scene
        self.origin = cfg.lidar_from_sensor[:3, 3]
        self.period = 1.0 / self.pattern.rate_hz
        self.culling = scene.culling(self.origin)

    def _return_probability(self, r: np.ndarray, refl: np.ndarray, size_m: np.ndarray) -> np.ndarray:
        footprint = np.maximum(r * math.radians(self.cfg.beam_divergence_deg), 1e-6)
        fill = np.clip(size_m / footprint, 0.0, 1.0)
        r50 = self.cfg.half_return_range_m * np.sqrt(np.maximum(refl * fill, 1e-9))
        return (1.0 - self.cfg.dropout) / (1.0 + (r / r50) ** self.cfg.falloff_power)

    def scan(
        self,
        frame_index: int,
        t_frame: float,
        drone: DroneModel | None,
        trajectory: Trajectory | None,
        rng: np.random.Generator,
    ) -> ScanResult:
        """Simulate frame ``frame_index`` stamped ``t_frame`` (its first beam)."""
        dirs = self._beams(frame_index)  # (N, 3) in L
        n = len(dirs)
        t_beam = t_frame + np.arange(n) * (self.period / n)
        t_hit, part_scene = self.scene.intersect(self.origin, dirs, self.culling)
        kind = np.where(part_scene != -1, SCENE, NONE).astype(np.int8)
        refl = self.scene.reflectivity(part_scene)
        size = np.full(n, np.inf)  # scene surfaces fill the beam
        drone_part = np.full(n, -1, np.int64)
        if drone is not None and trajectory is not None:
            self._cast_drone(dirs, t_beam, drone, trajectory, rng, t_hit, kind, refl, size, drone_part)
        hit = kind != NONE
        hit &= (t_hit >= self.cfg.min_range_m) & (t_hit <= self.cfg.max_range_m)
        p_ret = np.zeros(n)
        p_ret[hit] = self._return_probability(t_hit[hit], refl[hit], size[hit])
        hit &= rng.random(n) < p_ret
        r = t_hit[hit] + rng.normal(0.0, self.cfg.range_noise_m, size=int(hit.sum()))
        points = np.zeros((n, 3))
        points[hit] = self.origin + dirs[hit] * r[:, None]
        kind[~hit] = NONE
        drone_part[kind != DRONE] = -1
        return ScanResult(points, kind, t_beam, drone_part)

    def _cast_drone(self, dirs, t_beam, drone, trajectory, rng, t_hit, kind, refl, size, drone_part) -> None:
        t_mid = float(t_beam[len(t_beam) // 2])
        centre = trajectory.position(t_mid) - self.origin
        dist = float(np.linalg.norm(centre))
        reach = drone.radius + trajectory.max_speed * self.period / 2 + 0.05
        if dist <= reach:
            cand = np.arange(len(dirs))
        else:
            cos_lim = math.cos(math.asin(min(1.0, reach / dist)))
            cand = np.flatnonzero(dirs @ (centre / dist) >= cos_lim)
        if cand.size == 0:
            return
        tc = t_beam[cand]
        pos = trajectory.position(tc)  # (M, 3)
        rot = trajectory.attitude(tc)  # (M, 3, 3) world_from_body
        origin_body = np.einsum("mji,mj->mi", rot, self.origin - pos)  # R^T (o - p)
        dirs_body = np.einsum("mji,mj->mi", rot, dirs[cand])
        t_solid, p_solid = raycast.intersect_dense(drone.solid, origin_body, dirs_body, t_max=t_hit[cand])
        t_rotor, p_rotor = raycast.intersect_dense(
            drone.rotors, origin_body, dirs_body, t_max=np.minimum(t_solid, t_hit[cand])
        )
        rotor_first = (p_rotor >= 0) & (rng.random(cand.size) < drone.rotors.coverage[np.maximum(p_rotor, 0)])
        use_solid = (p_solid >= 0) & ~rotor_first
        for sel, t, p, prims, offset in (
            (rotor_first, t_rotor, p_rotor, drone.rotors, len(drone.solid)),
            (use_solid, t_solid, p_solid, drone.solid, 0),
        ):
            idx = cand[sel]
            t_hit[idx] = t[sel]
            kind[idx] = DRONE
            refl[idx] = prims.reflectivity[p[sel]]
            size[idx] = 2 * np.sort(prims.size[p[sel]], axis=1)[:, 1]  # the part's second-largest extent
            drone_part[idx] = p[sel] + offset


@dataclass(frozen=True)
class RadarConfig:
    """The mmWave radar (``radar_enhance_pcl``): detections of the drone by RCS and range, plus clutter."""

    enabled: bool = True
    name: str = "radar_enhance_pcl"
    rate_hz: float = 15.0
    translation_m: tuple[float, float, float] = (0.0, -0.2, -0.1)
    max_zenith_deg: float = 60.0
    reference_rcs_m2: float = 0.1
    reference_range_m: float = 30.0  # a reference-RCS drone there is detected max_probability / 2 of the time
    max_probability: float = 0.9
    points_per_detection: float = 2.0
    range_noise_m: float = 0.3
    angle_noise_deg: float = 1.5
    clutter_points: float = 0.3
    jitter_ms: float = 3.0


def radar_frame(
    cfg: RadarConfig, scene: Scene, drone: DroneModel, position: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """One radar frame: (N, 3) float64 points in L, or an empty ``(0,)`` array like the release's."""
    origin = np.asarray(cfg.translation_m, np.float64)
    to = position - origin
    r = float(np.linalg.norm(to))
    pts = []
    in_fov = r > 0 and to[2] / r >= math.cos(math.radians(cfg.max_zenith_deg))
    if in_fov:
        visible = scene.intersect(origin, (to / r)[None])[0][0] > r
        snr = drone.drone_type.rcs_m2 / cfg.reference_rcs_m2 * (cfg.reference_range_m / r) ** 4
        p_det = cfg.max_probability * snr / (1.0 + snr)
        if visible and rng.random() < p_det:
            k = 1 + rng.poisson(max(cfg.points_per_detection - 1, 0.0))
            rr = r + rng.normal(0, cfg.range_noise_m, k)
            d = to / r + rng.normal(0, math.radians(cfg.angle_noise_deg), (k, 3))
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            pts.append(origin + d * rr[:, None])
    n_clutter = rng.poisson(cfg.clutter_points)
    if n_clutter:
        cz = rng.uniform(math.cos(math.radians(cfg.max_zenith_deg)), 1.0, n_clutter)
        az = rng.uniform(0, 2 * np.pi, n_clutter)
        d = np.c_[np.sqrt(1 - cz**2) * np.cos(az), np.sqrt(1 - cz**2) * np.sin(az), cz]
        t, part = scene.intersect(origin, d)
        rr = np.where(part != -1, t, rng.uniform(5, 100, n_clutter))  # multipath ghosts in free sky
        pts.append(origin + d * rr[:, None])
    return np.concatenate(pts) if pts else np.zeros((0,))


__all__ = [
    "DRONE",
    "LidarConfig",
    "LidarSim",
    "NONE",
    "RadarConfig",
    "SCENE",
    "ScanResult",
    "beam_directions",
    "radar_frame",
]
