"""Fisheye camera rendering through ``MeiCamera``, and the drone's box in the rectified view.

Rendering by projection: every raw pixel is unprojected once to its ray (the model's exact inverse), so the
sky and scene seen through the lens are exactly what ``MeiCamera`` predicts; pixels outside the model's
domain stay black (the fisheye circle's corners). The drone, a few pixels wide, is drawn per frame by
casting ``supersample``^2 rays per pixel of its projected footprint against its geometry (anti-aliasing by
coverage; spinning rotors cover part of their discs). Exposure (a slowly drifting auto-exposure gain),
vignetting, shot and read noise and 8-bit quantisation come last.

Boxes (``bbox`` files) are computed from the drone's 3D hull through the rectified ``PinholeCamera``, so
they contain the projected geometry by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prinet.data.calib import CameraCalib
from prinet.data.sim import raycast
from prinet.data.sim.scene import Scene
from prinet.data.sim.uav import DroneModel
from prinet.geometry.se3 import invert

_CHUNK = 65536
_MAX_DRONE_SAMPLES = 200_000


@dataclass(frozen=True)
class ImageConfig:
    """Exposure and sensor noise of the cameras (8-bit DN units)."""

    exposure_gain: tuple[float, float] = (0.75, 1.25)
    exposure_period_s: tuple[float, float] = (4.0, 20.0)
    base_gain_dn: float = 190.0  # DN of radiance 1.0 at gain 1
    read_noise_dn: float = 1.2
    shot_noise_dn: float = 0.06  # variance per DN of signal
    vignetting: float = 0.25  # relative loss at 90 deg off axis
    supersample: int = 4
    png_compression: int = 1
    noise_bank_frames: int = 0  # 0: fresh noise per frame; N: slices of an N-frame bank (faster)

    def __post_init__(self) -> None:
        if self.supersample < 1:
            raise ValueError(f"ImageConfig.supersample: expected >= 1, found {self.supersample}")
        if not 0 <= self.png_compression <= 9:
            raise ValueError(f"ImageConfig.png_compression: expected 0..9, found {self.png_compression}")


class Exposure:
    """Auto-exposure gain over time: a smooth random function within ``exposure_gain``."""

    def __init__(self, cfg: ImageConfig, rng: np.random.Generator):
        self.lo, self.hi = cfg.exposure_gain
        self.periods = rng.uniform(*cfg.exposure_period_s, size=3)
        self.phases = rng.uniform(0, 2 * np.pi, size=3)

    def gain(self, t: float) -> float:
        s = np.mean(np.sin(2 * np.pi * t / self.periods + self.phases))  # in [-1, 1], usually |s| < 0.6
        return float(self.lo + (self.hi - self.lo) * (0.5 + 0.5 * np.clip(s / 0.6, -1, 1)))


@dataclass(frozen=True)
class PixelRays:
    """Every raw pixel's ray through one mounted camera: what rendering its background needs of the rig.

    ``chunks`` splits the valid pixels' flat indices into the chunks the scene is rendered in, each with the
    rays' directions in L (computed per chunk, as the renderer always has: a matmul's last bits may depend on
    how many rows it gets). ``off_axis``: angle between each pixel's ray and the optical axis.

    Shapes: valid (H, W) bool; chunks: ((M_i,) int64, (M_i, 3) float64) pairs; off_axis (H, W) rad.
    """

    valid: np.ndarray
    chunks: tuple[tuple[np.ndarray, np.ndarray], ...]
    off_axis: np.ndarray


def pixel_rays(calib: CameraCalib) -> PixelRays:
    """Unproject every raw pixel of ``calib``'s lens (the model's exact inverse) and mount the rays in L."""
    cam = calib.camera
    rot_lidar_from_cam = invert(calib.cam_from_lidar)[:3, :3]
    h, w = cam.height, cam.width
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays_cam, valid = cam.unproject(np.stack([u, v], axis=-1).reshape(-1, 2))  # (H*W, 3)
    idx = np.flatnonzero(valid)
    chunks = tuple(
        (sel, rays_cam[sel] @ rot_lidar_from_cam.T)
        for sel in (idx[s : s + _CHUNK] for s in range(0, idx.size, _CHUNK))
    )
    off_axis = np.arccos(np.clip(rays_cam[:, 2], -1, 1)).reshape(h, w)
    return PixelRays(valid.reshape(h, w), chunks, off_axis)


class CameraSim:
    """One fisheye camera of the rig, with the static background rendered once.

    ``rays``: this camera's :func:`pixel_rays`, when the caller keeps them across flights (computed here
    otherwise; the image is the same either way).
    """

    def __init__(
        self,
        calib: CameraCalib,
        scene: Scene,
        cfg: ImageConfig,
        rng: np.random.Generator,
        rays: PixelRays | None = None,
    ):
        self.calib = calib
        self.cam = calib.camera
        self.cfg = cfg
        self.scene = scene
        self.rng = rng
        self.exposure = Exposure(cfg, rng)
        lidar_from_cam = invert(calib.cam_from_lidar)
        self.rot_lidar_from_cam = lidar_from_cam[:3, :3]
        self.centre = lidar_from_cam[:3, 3]  # camera centre in L
        rays = pixel_rays(calib) if rays is None else rays
        h, w = self.cam.height, self.cam.width
        self.valid = rays.valid
        rad = np.zeros((h * w, 3))
        depth = np.full(h * w, np.inf)
        culling = scene.culling(self.centre)
        for sel, dirs_lidar in rays.chunks:
            rad[sel], depth[sel] = scene.radiance(self.centre, dirs_lidar, culling)
        self.background = rad.reshape(h, w, 3).astype(np.float32)
        self.depth = depth.reshape(h, w)
        vig = 1.0 - cfg.vignetting * (rays.off_axis / (np.pi / 2)) ** 2
        self.vignette = np.where(self.valid, vig, 0.0).astype(np.float32)[:, :, None]
        self._bank = None
        if cfg.noise_bank_frames > 0:
            self._bank = rng.standard_normal(h * w * 3 * cfg.noise_bank_frames, dtype=np.float32)

    # -- drone -------------------------------------------------------------------------------------
    def footprint(
        self, drone: DroneModel, pos: np.ndarray, rot: np.ndarray
    ) -> tuple[int, int, int, int] | None:
        """Raw-pixel window [u0, u1) x [v0, v1) that may show the drone, or None when it is out of view."""
        hull_lidar = drone.hull_points() @ rot.T + pos
        hull_cam = (hull_lidar - self.centre) @ self.rot_lidar_from_cam  # (K, 3)
        uv, ok = self.cam.project(hull_cam)
        if not ok.all():
            return None
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 1
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 2
        u0, v0 = max(u0, 0), max(v0, 0)
        u1, v1 = min(u1, self.cam.width), min(v1, self.cam.height)
        if u1 <= u0 or v1 <= v0:
            return None
        return int(u0), int(u1), int(v0), int(v1)

    def drone_layer(self, drone: DroneModel, pos: np.ndarray, rot: np.ndarray):
        """Coverage-weighted drone radiance over its footprint.

        Returns (window, alpha (h, w), radiance (h, w, 3)) or None; composite as
        ``bg * (1 - alpha) + radiance`` (radiance is already multiplied by coverage).
        """
        window = self.footprint(drone, pos, rot)
        if window is None:
            return None
        u0, u1, v0, v1 = window
        n_px = (u1 - u0) * (v1 - v0)
        s = max(1, min(self.cfg.supersample, int(np.sqrt(_MAX_DRONE_SAMPLES / n_px))))
        offs = (np.arange(s) + 0.5) / s - 0.5
        uu, vv = np.meshgrid(np.arange(u0, u1, dtype=np.float64), np.arange(v0, v1, dtype=np.float64))
        ou, ov = np.meshgrid(offs, offs)
        su = (uu.reshape(-1, 1) + ou.reshape(1, -1)).ravel()  # (n_px * s^2,)
        sv = (vv.reshape(-1, 1) + ov.reshape(1, -1)).ravel()
        rays_cam, ok = self.cam.unproject(np.stack([su, sv], axis=-1))
        dirs_lidar = rays_cam @ self.rot_lidar_from_cam.T
        origin_body = rot.T @ (self.centre - pos)
        dirs_body = dirs_lidar @ rot  # R^T d per row
        t_solid, part = raycast.intersect_single_origin(drone.solid, origin_body, dirs_body)
        t_rotor, _ = raycast.intersect_single_origin(drone.rotors, origin_body, dirs_body)
        bg_depth = np.repeat(self.depth[v0:v1, u0:u1].ravel(), s * s)
        solid = ok & (t_solid < bg_depth)
        rotor = ok & (t_rotor < np.minimum(t_solid, bg_depth))
        value = np.zeros((len(su), 3))
        if solid.any():
            pts = origin_body + dirs_body[solid] * t_solid[solid, None]
            n_world = raycast.normals(drone.solid, part[solid], pts) @ rot.T
            value[solid] = self.scene.shade(drone.solid.albedo[part[solid]], n_world)
        cov = float(drone.rotors.coverage[0])
        rotor_rad = self.scene.shade(drone.rotors.albedo[:1], np.array([[0.0, 0.0, -1.0]]))[0]
        alpha = solid.astype(np.float64)
        # a rotor disc in front lets (1 - cov) of what lies behind through
        value[rotor] = cov * rotor_rad + (1 - cov) * value[rotor]
        alpha[rotor] = cov + (1 - cov) * alpha[rotor]
        h, w = v1 - v0, u1 - u0
        alpha_px = alpha.reshape(h * w, s * s).mean(axis=1).reshape(h, w)
        value_px = value.reshape(h * w, s * s, 3).mean(axis=1).reshape(h, w, 3)
        return window, alpha_px, value_px

    def radiance(self, drone: DroneModel | None, pos=None, rot=None) -> np.ndarray:
        """Linear radiance image with the drone at (pos, rot) (world_from_body), before exposure.

        Shapes: -> (H, W, 3) float32.
        """
        img = self.background.copy()
        if drone is not None:
            layer = self.drone_layer(drone, pos, rot)
            if layer is not None:
                (u0, u1, v0, v1), alpha, value = layer
                patch = img[v0:v1, u0:u1]
                img[v0:v1, u0:u1] = patch * (1 - alpha[:, :, None]).astype(np.float32) + value.astype(
                    np.float32
                )
        return img

    def expose(self, radiance: np.ndarray, t: float) -> np.ndarray:
        """Gain, vignetting, noise, 8-bit quantisation. Shapes: (H, W, 3) float32 -> (H, W, 3) uint8 RGB."""
        gain = np.float32(self.exposure.gain(t) * self.cfg.base_gain_dn)
        signal = radiance * self.vignette * gain
        np.minimum(signal, 255.0, out=signal)
        if self._bank is not None:
            n = signal.size
            start = int(self.rng.integers(0, self._bank.size - n + 1))
            noise = self._bank[start : start + n].reshape(signal.shape)
        else:
            noise = self.rng.standard_normal(signal.shape, dtype=np.float32)
        sigma = np.sqrt(np.float32(self.cfg.read_noise_dn**2) + np.float32(self.cfg.shot_noise_dn) * signal)
        signal += noise * sigma
        np.clip(signal, 0.0, 255.0, out=signal)
        return (signal + 0.5).astype(np.uint8)

    # -- rectified boxes ----------------------------------------------------------------------------
    def rect_box(self, drone: DroneModel, pos: np.ndarray, rot: np.ndarray) -> np.ndarray | None:
        """Tight box [u0, v0, u1, v1] of the drone's hull in the rectified view, clipped to the image;
        None when the drone is outside the view or hidden behind the scene. Shapes: -> (4,)."""
        rect = self.calib.rectified
        rect_from_lidar = self.calib.rect_from_lidar
        hull_lidar = drone.hull_points() @ rot.T + pos
        pts_rect = hull_lidar @ rect_from_lidar[:3, :3].T + rect_from_lidar[:3, 3]
        uv, ok = rect.project(pts_rect)
        if not ok.all():
            return None
        lo = np.maximum(uv.min(axis=0), -0.5)
        hi = np.minimum(uv.max(axis=0), [rect.width - 0.5, rect.height - 0.5])
        if np.any(hi <= lo):
            return None
        to_drone = pos - self.centre
        dist = float(np.linalg.norm(to_drone))
        t_scene, _ = self.scene.intersect(self.centre, (to_drone / dist)[None])
        if t_scene[0] < dist:
            return None
        return np.array([lo[0], lo[1], hi[0], hi[1]])
