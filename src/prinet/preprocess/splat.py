"""3DPCS: splat sparse LiDAR points into a dense depth map (paper eqs. (7)-(8)), and the geometric tensor.

Eq. (7) projects each point with a virtual pinhole camera; a point lands on the pixel whose centre is
nearest (``col = floor(u + 0.5)``). The z-buffer keeps the minimum depth per pixel; eq. (8) then gives
every pixel the minimum depth over points within L-infinity distance ``R`` — a grey erosion of the
z-buffer (empty = +inf) with a (2R+1)x(2R+1) square, which ``cv2.erode`` computes exactly.

Speed: only the bounding box of the hit pixels (grown by R) is allocated, eroded and written; the rest of
the output comes from ``np.zeros`` (lazily zeroed pages). ``bench/splat.py`` measures it against a
whole-image ``np.minimum.at`` + erosion version and the slow loop of ``tests/reference/splat_loop.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike

from prinet.geometry.camera import PinholeCamera

DROP_REASONS = ("non_finite", "behind_camera", "outside_image")
CHANNELS = ("depth", "u", "v", "hit", "sparse_depth")
_EMPTY_ABOVE = np.float32(1e38)  # larger than any depth: marks empty pixels during the erosion


@dataclass(frozen=True)
class Splat:
    """Result of :func:`splat_depth`.

    Attributes:
        depth: (H, W) float32, eq. (8): min depth (m, camera z) within L-inf radius R; 0 where no point.
        hits: (H, W) bool, ``depth > 0``.
        sparse_depth: (H, W) float32, the z-buffer before splatting (min depth per pixel, 0 where empty).
        dropped: points left out, per reason in :data:`DROP_REASONS`.
        n_kept: points that landed in the image.
    """

    depth: np.ndarray
    hits: np.ndarray
    sparse_depth: np.ndarray
    dropped: dict[str, int]
    n_kept: int


def _check_radius(radius: int) -> int:
    if isinstance(radius, bool) or not isinstance(radius, (int, np.integer)) or radius < 0:
        raise ValueError(f"radius: expected a non-negative integer (pixels), found {radius!r}")
    return int(radius)


def project_to_pixels(
    points_cam: ArrayLike, camera: PinholeCamera
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Eq. (7): pixel (row, col) and depth of each point that lands in the image, plus drop counts.

    Shapes: points_cam (N, 3) -> rows (M,) int64, cols (M,) int64, depth (M,) float32, dropped dict.
    """
    pts = np.asarray(points_cam, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_cam: expected shape (N, 3), found {pts.shape}")
    xyz = np.ascontiguousarray(pts.T)  # (3, N): contiguous rows make every pass below ~2x faster
    x, y, z = xyz
    finite = np.isfinite(xyz).all(axis=0)
    front = finite & (z > 0)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):  # rows not in front are masked out
        u = camera.fx * x / z + camera.cx
        v = camera.fy * y / z + camera.cy
    # Nearest pixel centre; the half-open range keeps border points on the image exactly once.
    inside = front & (u >= -0.5) & (u < camera.width - 0.5) & (v >= -0.5) & (v < camera.height - 0.5)
    n_finite, n_front, n_inside = int(finite.sum()), int(front.sum()), int(inside.sum())
    dropped = {
        "non_finite": len(z) - n_finite,
        "behind_camera": n_finite - n_front,
        "outside_image": n_front - n_inside,
    }
    idx = np.flatnonzero(inside)
    cols = np.floor(u[idx] + 0.5).astype(np.int64)
    rows = np.floor(v[idx] + 0.5).astype(np.int64)
    return rows, cols, z[idx].astype(np.float32), dropped


def splat_depth(points_cam: ArrayLike, camera: PinholeCamera, radius: int) -> Splat:
    """3DPCS depth map of camera-frame points (eq. (7)-(8)); non-finite points are dropped and counted.

    Shapes: points_cam (N, 3) metres in the virtual camera frame -> :class:`Splat` of (H, W) maps.
    """
    radius = _check_radius(radius)
    rows, cols, z, dropped = project_to_pixels(points_cam, camera)
    h, w = camera.height, camera.width
    depth = np.zeros((h, w), np.float32)
    sparse = np.zeros((h, w), np.float32)
    hits = np.zeros((h, w), bool)
    if len(z):
        # Work only on the hit pixels' bounding box grown by R: outside it nothing is within reach.
        r0, r1 = max(int(rows.min()) - radius, 0), min(int(rows.max()) + radius + 1, h)
        c0, c1 = max(int(cols.min()) - radius, 0), min(int(cols.max()) + radius + 1, w)
        zbuf = np.full((r1 - r0, c1 - c0), np.inf, np.float32)
        np.minimum.at(zbuf.reshape(-1), (rows - r0) * (c1 - c0) + (cols - c0), z)
        region = depth[r0:r1, c0:c1]  # a view: OpenCV writes straight into the output
        # inf (empty) -> 0 with one SIMD pass each
        cv2.threshold(zbuf, _EMPTY_ABOVE, 0, cv2.THRESH_TOZERO_INV, dst=sparse[r0:r1, c0:c1])
        if radius:
            kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
            cv2.erode(zbuf, kernel, dst=region, borderType=cv2.BORDER_CONSTANT, borderValue=float(np.inf))
            cv2.threshold(region, _EMPTY_ABOVE, 0, cv2.THRESH_TOZERO_INV, dst=region)
        else:
            region[...] = sparse[r0:r1, c0:c1]
        np.greater(region, 0, out=hits[r0:r1, c0:c1])
    return Splat(depth=depth, hits=hits, sparse_depth=sparse, dropped=dropped, n_kept=len(z))


@dataclass(frozen=True)
class GeoConfig:
    """The geometric tensor's channels and their normalisation (DESIGN.md "Geometric tensor").

    Channels (any order, any subset of :data:`CHANNELS`):
      - ``depth``: splatted depth / ``max_depth_m``, clipped to [0, 1]; 0 where no point.
      - ``u``, ``v``: the pixel's place in the FULL virtual image, mapped to [-1, 1] (left/top edge centre
        -> -1, right/bottom -> +1), so a ROI crop keeps its position in the frame.
      - ``hit``: 1 where the splatted map has a depth, else 0.
      - ``sparse_depth``: the z-buffer before splatting, normalised like ``depth`` (measured vs filled).
    """

    channels: tuple[str, ...] = CHANNELS
    radius: int = 3
    max_depth_m: float = 100.0

    def __post_init__(self) -> None:
        unknown = [c for c in self.channels if c not in CHANNELS]
        if unknown or not self.channels or len(set(self.channels)) != len(self.channels):
            raise ValueError(
                f"GeoConfig.channels: expected distinct names from {CHANNELS}, found {self.channels}"
            )
        _check_radius(self.radius)
        if not self.max_depth_m > 0:
            raise ValueError(f"GeoConfig.max_depth_m: expected > 0, found {self.max_depth_m!r}")


@dataclass(frozen=True)
class GeoTensor:
    """A geometric tensor with its channel names and the splat it came from."""

    tensor: np.ndarray  # (C, H, W) float32
    channels: tuple[str, ...]
    splat: Splat = field(repr=False)


def geometric_tensor(
    points_cam: ArrayLike,
    camera: PinholeCamera,
    config: GeoConfig = GeoConfig(),
    full_camera: PinholeCamera | None = None,
) -> GeoTensor:
    """Render the geometric tensor of eq. (8) (+ DESIGN's extra channels) for camera-frame points.

    ``camera`` is the virtual camera the map is rendered with (the full rectified camera, or its
    ``crop_scale`` for a ROI); ``full_camera`` is the full-frame camera the ``u``/``v`` channels refer to
    (default: ``camera`` itself).

    Shapes: points_cam (N, 3) -> tensor (C, H, W) float32, C = len(config.channels).
    """
    splat = splat_depth(points_cam, camera, config.radius)
    full = camera if full_camera is None else full_camera
    h, w = camera.height, camera.width
    planes = []
    for name in config.channels:
        if name == "depth":
            planes.append(np.minimum(splat.depth / np.float32(config.max_depth_m), 1.0))
        elif name == "sparse_depth":
            planes.append(np.minimum(splat.sparse_depth / np.float32(config.max_depth_m), 1.0))
        elif name == "hit":
            planes.append(splat.hits.astype(np.float32))
        else:
            # crop pixel -> full-image pixel through the shared ray: u_full = (u - cx)/fx * fx_full + cx_full
            if name == "u":
                coord = (np.arange(w) - camera.cx) / camera.fx * full.fx + full.cx
                norm = (2.0 * coord / max(full.width - 1, 1) - 1.0).astype(np.float32)
                planes.append(np.broadcast_to(norm[None, :], (h, w)))
            else:
                coord = (np.arange(h) - camera.cy) / camera.fy * full.fy + full.cy
                norm = (2.0 * coord / max(full.height - 1, 1) - 1.0).astype(np.float32)
                planes.append(np.broadcast_to(norm[:, None], (h, w)))
    tensor = np.ascontiguousarray(np.stack(planes, axis=0), dtype=np.float32)
    return GeoTensor(tensor=tensor, channels=tuple(config.channels), splat=splat)
