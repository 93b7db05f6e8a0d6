"""The ground station's surroundings: ground (a roof), a parapet, buildings, trees, and the sky.

All geometry is in the LiDAR/world frame L (z up, origin at the Avia). The sky model gives linear radiance
(1.0 = a bright overcast sky, values above 1 blow out after exposure) for any direction: a blue gradient
from zenith to horizon, the sun with its glare halo, and clouds drawn from fractal value noise on a cloud
layer. Surfaces are lit by the sun (Lambert) plus sky ambient. Default distances keep the scene outside the
flight region of the default trajectories (buildings beyond 50 m horizontally, trees shorter than a drone
flying within 40 degrees of the zenith at their distance), so drones never fly into them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prinet.data.sim import raycast
from prinet.data.sim.raycast import BOX, CYLINDER, ELLIPSOID, Primitives

GROUND = -2  # part index of the ground plane in hits (-1: nothing)


@dataclass(frozen=True)
class SceneConfig:
    """Random scene and sky of one sequence (ranges are drawn per sequence)."""

    ground_z_m: float = -1.5
    parapet_distance_m: float = 6.0
    parapet_height_m: float = 1.0
    n_buildings: tuple[int, int] = (3, 8)
    building_distance_m: tuple[float, float] = (50.0, 120.0)
    building_height_m: tuple[float, float] = (8.0, 45.0)
    building_size_m: tuple[float, float] = (10.0, 40.0)
    n_trees: tuple[int, int] = (2, 10)
    tree_distance_m: tuple[float, float] = (12.0, 45.0)
    tree_height_m: tuple[float, float] = (4.0, 10.0)
    cloud_cover: tuple[float, float] = (0.0, 0.7)
    cloud_height_m: float = 1500.0
    cloud_scale_m: float = 900.0
    sun_elevation_deg: tuple[float, float] = (20.0, 80.0)
    sky_brightness: tuple[float, float] = (0.7, 1.0)


def _smooth(x: np.ndarray) -> np.ndarray:
    return x * x * (3 - 2 * x)


class Sky:
    """Sky radiance for directions in L (see the module docstring)."""

    def __init__(self, cfg: SceneConfig, rng: np.random.Generator):
        elev = np.radians(rng.uniform(*cfg.sun_elevation_deg))
        az = rng.uniform(0, 2 * np.pi)
        self.sun_dir = np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)])
        self.cover = float(rng.uniform(*cfg.cloud_cover))
        self.brightness = float(rng.uniform(*cfg.sky_brightness))
        self.cloud_height = cfg.cloud_height_m
        self.cloud_scale = cfg.cloud_scale_m
        self._lattice = rng.random((4, 64, 64))  # value noise, one lattice per octave
        self._offset = rng.uniform(0, 64, size=(4, 2))

    def _noise(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        total = np.zeros_like(x)
        amp, norm = 1.0, 0.0
        for k in range(4):
            freq = 2.0**k
            u = x * freq + self._offset[k, 0]
            v = y * freq + self._offset[k, 1]
            iu, iv = np.floor(u), np.floor(v)
            fu, fv = _smooth(u - iu), _smooth(v - iv)
            i0, j0 = iu.astype(np.int64) % 64, iv.astype(np.int64) % 64
            i1, j1 = (i0 + 1) % 64, (j0 + 1) % 64
            lat = self._lattice[k]
            top = lat[i0, j0] * (1 - fu) + lat[i1, j0] * fu
            bot = lat[i0, j1] * (1 - fu) + lat[i1, j1] * fu
            total += amp * (top * (1 - fv) + bot * fv)
            norm += amp
            amp *= 0.5
        return total / norm

    def cloud_alpha(self, dirs: np.ndarray) -> np.ndarray:
        """Cloud opacity 0..1 of each direction. Shapes: (N, 3) -> (N,)."""
        dz = dirs[:, 2]
        up = dz > 0.02
        alpha = np.zeros(len(dirs))
        if self.cover <= 0 or not up.any():
            return alpha
        scale = self.cloud_height / dz[up] / self.cloud_scale
        n = self._noise(dirs[up, 0] * scale, dirs[up, 1] * scale)
        threshold = 1.0 - self.cover
        dense = np.clip((n - threshold) / 0.12, 0.0, 1.0)
        fade = np.clip((dz[up] - 0.02) / 0.15, 0.0, 1.0)  # thin out towards the horizon (aliasing)
        alpha[up] = dense * (0.4 + 0.6 * fade)
        return alpha

    def radiance(self, dirs: np.ndarray) -> np.ndarray:
        """Linear RGB radiance of the sky. Shapes: dirs (N, 3) unit -> (N, 3) float64."""
        dz = np.clip(dirs[:, 2], 0.0, 1.0)
        mix = (1.0 - dz) ** 2
        zenith = np.array([0.28, 0.45, 0.85])
        horizon = np.array([0.72, 0.80, 0.92])
        sky = zenith * (1 - mix[:, None]) + horizon * mix[:, None]
        ang = np.arccos(np.clip(dirs @ self.sun_dir, -1.0, 1.0))
        halo = 2.0 * np.exp(-ang / 0.07) + 0.6 * np.exp(-ang / 0.25) + 0.15 * np.exp(-ang / 0.8)
        alpha = self.cloud_alpha(dirs)
        cloud = (0.62 + 0.3 * alpha + 0.6 * np.exp(-ang / 0.35))[:, None] * np.array([0.97, 0.97, 0.99])
        out = sky * (1 - alpha[:, None]) + cloud * alpha[:, None] + halo[:, None] * (1 - 0.5 * alpha[:, None])
        disc = 30.0 * np.exp(-((ang / 0.012) ** 2)) * (1 - 0.85 * alpha)  # blown-out sun and its glare
        return (out + disc[:, None]) * self.brightness


def _no_primitives() -> Primitives:
    empty = raycast.make(BOX, (0, 0, 0), (1, 1, 1), (0, 0, 0), 0.0)
    return Primitives(**{k: v[:0] for k, v in vars(empty).items()})


class Scene:
    """Static solids of one sequence plus the ground plane, with shading."""

    def __init__(self, cfg: SceneConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.ground_z = cfg.ground_z_m
        self.ground_albedo = np.array([0.30, 0.29, 0.27])  # a concrete roof
        self.ground_reflectivity = 0.3
        self.sky = Sky(cfg, rng)
        parts = []
        z0 = cfg.ground_z_m
        d, h = cfg.parapet_distance_m, cfg.parapet_height_m
        walls = (
            ((d, 0, 0.15, d), (-d, 0, 0.15, d), (0, d, d, 0.15), (0, -d, d, 0.15)) if d > 0 and h > 0 else ()
        )
        for cx, cy, hx, hy in walls:  # the roof's parapet (none when distance or height is 0)
            parts.append(raycast.make(BOX, (cx, cy, z0 + h / 2), (hx, hy, h / 2), (0.45, 0.44, 0.42), 0.35))
        for _ in range(rng.integers(cfg.n_buildings[0], cfg.n_buildings[1] + 1)):
            dist, az = rng.uniform(*cfg.building_distance_m), rng.uniform(0, 2 * np.pi)
            height = rng.uniform(*cfg.building_height_m)
            sx, sy = rng.uniform(*cfg.building_size_m, size=2) / 2
            c, s = np.cos(az), np.sin(az)
            rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
            centre = (dist * c, dist * s, z0 + height / 2)
            albedo = rng.uniform(0.25, 0.6) * np.array([1.0, rng.uniform(0.93, 1.0), rng.uniform(0.85, 1.0)])
            parts.append(
                raycast.make(BOX, centre, (sx, sy, height / 2), albedo, rng.uniform(0.25, 0.6), rot=rot)
            )
        for _ in range(rng.integers(cfg.n_trees[0], cfg.n_trees[1] + 1)):
            dist, az = rng.uniform(*cfg.tree_distance_m), rng.uniform(0, 2 * np.pi)
            height = rng.uniform(*cfg.tree_height_m)
            x, y = dist * np.cos(az), dist * np.sin(az)
            trunk_h = 0.4 * height
            crown_r = rng.uniform(0.2, 0.35) * height
            parts.append(
                raycast.make(
                    CYLINDER, (x, y, z0 + trunk_h / 2), (0.15, 0.15, trunk_h / 2), (0.14, 0.10, 0.07), 0.4
                )
            )
            crown = (crown_r, crown_r, (height - trunk_h) / 2 + 0.1)
            parts.append(
                raycast.make(
                    ELLIPSOID,
                    (x, y, z0 + (height + trunk_h) / 2),
                    crown,
                    np.array([0.07, 0.13, 0.05]) * rng.uniform(0.8, 1.3),
                    0.45,
                )
            )
        self.prims: Primitives = raycast.concat(parts) if parts else _no_primitives()

    def culling(self, origin: np.ndarray) -> raycast.SensorCulling:
        """Culling windows for rays from ``origin`` (build once per sensor, pass to :meth:`intersect`)."""
        return raycast.SensorCulling(self.prims, origin)

    def intersect(
        self, origin: np.ndarray, dirs: np.ndarray, culling: raycast.SensorCulling | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """First hit (distance, part; ``GROUND`` for the ground, -1 for sky) of rays from one point.

        Shapes: origin (3,), dirs (N, 3) unit -> t (N,), part (N,).
        """
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(dirs[:, 2] < -1e-9, (self.ground_z - origin[2]) / dirs[:, 2], np.inf)
        t_ground = np.where(t_ground > 0, t_ground, np.inf)
        t, part = raycast.intersect_single_origin(self.prims, origin, dirs, t_max=t_ground, culling=culling)
        on_ground = (part < 0) & np.isfinite(t_ground)
        return np.where(on_ground, t_ground, t), np.where(on_ground, GROUND, part)

    def reflectivity(self, part: np.ndarray) -> np.ndarray:
        """LiDAR reflectivity of hit parts (ground included). Shapes: (N,) -> (N,)."""
        refl = np.where(part == GROUND, self.ground_reflectivity, 0.0)
        solid = part >= 0
        refl[solid] = self.prims.reflectivity[part[solid]]
        return refl

    def shade(self, albedo: np.ndarray, normal: np.ndarray) -> np.ndarray:
        """Radiance of Lambertian surfaces under sun + sky. Shapes: albedo (N, 3), normal (N, 3) -> (N, 3)."""
        sun = np.clip(normal @ self.sky.sun_dir, 0.0, None)
        sky = 0.5 + 0.5 * normal[:, 2]
        light = 0.18 + 0.35 * sky + 1.1 * sun
        return albedo * light[:, None] * self.sky.brightness

    def radiance(
        self, origin: np.ndarray, dirs: np.ndarray, culling: raycast.SensorCulling | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """What a camera at ``origin`` sees along ``dirs``: linear RGB and the distance (inf for sky).

        Shapes: origin (3,), dirs (N, 3) unit -> (N, 3), (N,).
        """
        t, part = self.intersect(origin, dirs, culling)
        out = self.sky.radiance(dirs)
        hit = part != -1
        if hit.any():
            pts = origin + dirs[hit] * t[hit, None]
            p = part[hit]
            albedo = np.where((p == GROUND)[:, None], self.ground_albedo, self.prims.albedo[np.maximum(p, 0)])
            normal = np.tile([0.0, 0.0, 1.0], (len(p), 1))
            solid = p >= 0
            if solid.any():
                normal[solid] = raycast.normals(self.prims, p[solid], pts[solid])
            out[hit] = self.shade(albedo, normal)
        return out, t
