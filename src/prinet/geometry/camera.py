"""Camera models: Mei's unified (omnidirectional) model and the pinhole model, plus rectification maps.

Pixel coordinates ``uv`` are (column, row) with pixel centres at integers, as in OpenCV. A box is
``[u0, v0, u1, v1]`` in the same coordinates. Camera frame: z along the optical axis, x to the right of the
image, y down.

``MeiCamera`` implements equations (1)-(3) of the paper and is identical to OpenCV's ``cv2.omnidir``
(``projectPoints`` with zero skew), which the tests check to 1e-9 px in float64.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from prinet.geometry.se3 import check_pose

_UNDISTORT_ITERS = 30
_CHUNK = 32768  # points per chunk in MeiCamera.project
_UNDISTORT_TOL = 1e-15  # on the normalised plane; ~1e-12 px at f ~ 2000 px


def _points3(p: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(p, dtype=np.float64)
    if a.ndim < 1 or a.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (..., 3), found {a.shape}")
    return a


def _pixels(uv: ArrayLike, name: str = "uv") -> np.ndarray:
    a = np.asarray(uv, dtype=np.float64)
    if a.ndim < 1 or a.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (..., 2), found {a.shape}")
    return a


def _check_intrinsics(obj: Any, names: tuple[str, ...]) -> None:
    cls = type(obj).__name__
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{cls}.{name}: expected a finite number, found {value!r}")
    for name in ("fx", "fy"):
        if getattr(obj, name) <= 0:
            raise ValueError(f"{cls}.{name}: focal length must be > 0, found {getattr(obj, name)!r}")
    for name in ("width", "height"):
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ValueError(f"{cls}.{name}: expected a positive integer, found {value!r}")


def _from_dict(cls: type, data: dict, source: str) -> Any:
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a mapping for {cls.__name__}, found {type(data).__name__}")
    names = [f.name for f in dataclasses.fields(cls)]
    extra = sorted(set(data) - set(names) - {"model"})
    missing = [n for n in names if n not in data]
    if extra or missing:
        what = f"unknown key {extra[0]!r}" if extra else f"missing key {missing[0]!r}"
        raise ValueError(f"{source}: {what} for {cls.__name__} (keys: {', '.join(names)})")
    kwargs = {n: (int(data[n]) if n in ("width", "height") else float(data[n])) for n in names}
    return cls(**kwargs)


@dataclass(frozen=True)
class PinholeCamera:
    """An ideal perspective camera: the rectified views and the virtual camera of 3DPCS (eq. (7))."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        _check_intrinsics(self, ("fx", "fy", "cx", "cy"))

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the paper's name
        """Intrinsic matrix. Shapes: (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hw(self) -> tuple[int, int]:
        return (self.height, self.width)

    @classmethod
    def from_fov(cls, fov_deg: float, width: int, height: int) -> PinholeCamera:
        """A centred camera with square pixels and horizontal field of view ``fov_deg`` (0 < fov < 180)."""
        if not 0.0 < fov_deg < 180.0:
            raise ValueError(f"fov_deg: expected 0 < fov_deg < 180, found {fov_deg!r}")
        f = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0, int(width), int(height))

    def project(self, p_cam: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points to pixels; points not in front of the camera (z <= 0) are invalid.

        Shapes: p_cam (..., 3) -> uv (..., 2) float64, valid (...) bool. Invalid entries get uv = 0.
        """
        p = _points3(p_cam, "p_cam")
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        valid = np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & (z > 0)
        z_safe = np.where(valid, z, 1.0)
        uv = np.stack([self.fx * x / z_safe + self.cx, self.fy * y / z_safe + self.cy], axis=-1)
        uv[~valid] = 0.0
        return uv, valid

    def unproject(self, uv: ArrayLike, depth: ArrayLike = 1.0) -> np.ndarray:
        """Camera-frame points at ``depth`` (their z) behind pixels ``uv``.

        Shapes: uv (..., 2), depth scalar or (...) -> (..., 3).
        """
        uv = _pixels(uv)
        depth = np.asarray(depth, dtype=np.float64)
        x = (uv[..., 0] - self.cx) / self.fx
        y = (uv[..., 1] - self.cy) / self.fy
        return np.stack([x * depth, y * depth, np.broadcast_to(depth, x.shape)], axis=-1)

    def crop_scale(self, bbox: ArrayLike, out_hw: tuple[int, int]) -> PinholeCamera:
        """The camera that sees exactly the crop ``bbox`` = [u0, v0, u1, v1], resized to ``out_hw``.

        The box edges map to the output image's edges (u0 -> -0.5, u1 -> W_out - 0.5), the same affine map
        as :func:`crop_affine`, so an image cropped with that matrix and points projected with this camera agree.
        """
        a = crop_affine(bbox, out_hw)
        out_h, out_w = out_hw
        return PinholeCamera(
            self.fx * a[0, 0],
            self.fy * a[1, 1],
            self.cx * a[0, 0] + a[0, 2],
            self.cy * a[1, 1] + a[1, 2],
            int(out_w),
            int(out_h),
        )

    def to_dict(self) -> dict:
        return {"model": "pinhole", **dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, data: dict, source: str = "camera") -> PinholeCamera:
        return _from_dict(cls, data, source)


def crop_affine(bbox: ArrayLike, out_hw: tuple[int, int]) -> np.ndarray:
    """The 2x3 affine (for ``cv2.warpAffine``) taking the box ``[u0, v0, u1, v1]`` onto an ``out_hw`` image.

    Shapes: bbox (4,) -> (2, 3) float64.
    """
    box = np.asarray(bbox, dtype=np.float64)
    if box.shape != (4,) or not np.all(np.isfinite(box)):
        raise ValueError(f"bbox: expected 4 finite values [u0, v0, u1, v1], found {box.tolist()}")
    u0, v0, u1, v1 = box
    if u1 <= u0 or v1 <= v0:
        raise ValueError(f"bbox: expected u1 > u0 and v1 > v0, found {box.tolist()}")
    out_h, out_w = out_hw
    if out_h <= 0 or out_w <= 0:
        raise ValueError(f"out_hw: expected positive sizes, found {out_hw}")
    sx, sy = out_w / (u1 - u0), out_h / (v1 - v0)
    return np.array([[sx, 0.0, -u0 * sx - 0.5], [0.0, sy, -v0 * sy - 0.5]])


@dataclass(frozen=True)
class MeiCamera:
    """Mei's unified projection model (unit sphere, mirror parameter xi, radial-tangential distortion).

    Equations (1)-(3) of the paper; Kalibr's ``omni-radtan`` model; OpenCV's ``cv2.omnidir`` with zero skew.
    """

    xi: float
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float
    k2: float
    p1: float
    p2: float
    width: int
    height: int

    def __post_init__(self) -> None:
        _check_intrinsics(self, ("xi", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"))
        if self.xi < 0:
            raise ValueError(f"MeiCamera.xi: mirror parameter must be >= 0, found {self.xi!r}")

    @property
    def K(self) -> np.ndarray:  # noqa: N802
        """Intrinsic matrix. Shapes: (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def D(self) -> np.ndarray:  # noqa: N802
        """Distortion (k1, k2, p1, p2) as OpenCV wants it. Shapes: (1, 4)."""
        return np.array([[self.k1, self.k2, self.p1, self.p2]])

    @property
    def min_zs(self) -> float:
        """Smallest unit-sphere z the model images: -xi (behind the mirror) or, for xi > 1, -1/xi where the
        projection folds back on itself (its radius stops growing with the angle)."""
        return -min(self.xi, 1.0 / self.xi) if self.xi > 0 else 0.0

    def distort(self, m: ArrayLike) -> np.ndarray:
        """Equation (2): undistorted -> distorted normalised coordinates. Shapes: (..., 2) -> (..., 2)."""
        m = _pixels(m, "m")
        x, y = m[..., 0], m[..., 1]
        xd, yd = self._distort_xy(x, y)
        return np.stack([xd, yd], axis=-1)

    def _distort_xy(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xx, yy, xy = x * x, y * y, x * y
        r2 = xx + yy
        radial = 1.0 + r2 * (self.k1 + self.k2 * r2)
        xd = x * radial + 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * xx)
        yd = y * radial + self.p1 * (r2 + 2.0 * yy) + 2.0 * self.p2 * xy
        return xd, yd

    def project(self, p_cam: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-frame points to raw (distorted) pixels, equations (1)-(3).

        A point is valid when it is finite, not at the centre, and its unit-sphere z exceeds
        :attr:`min_zs` (so ``z_s + xi > 0``). Image bounds are not part of validity (see :meth:`in_image`).

        Shapes: p_cam (..., 3) -> uv (..., 2) float64, valid (...) bool. Invalid entries get uv = 0.
        """
        p = _points3(p_cam, "p_cam")
        flat = p.reshape(-1, 3)
        uv = np.empty((len(flat), 2))
        valid = np.empty(len(flat), bool)
        # Cache-sized chunks: temporaries stay in L2 and are reused, about 2x faster than one pass.
        for i in range(0, len(flat), _CHUNK):
            self._project_chunk(flat[i : i + _CHUNK], uv[i : i + _CHUNK], valid[i : i + _CHUNK])
        return uv.reshape(p.shape[:-1] + (2,)), valid.reshape(p.shape[:-1])

    def _project_chunk(self, p: np.ndarray, uv: np.ndarray, valid: np.ndarray) -> None:
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        norm = np.sqrt(x * x + y * y + z * z)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            valid[:] = np.isfinite(norm) & (norm > 0) & (z > self.min_zs * norm)  # z_s > min_zs
            # eq. (1): x_m = x_s / (z_s + xi) = x / (z + xi |p|); one reciprocal serves both axes
            inv = 1.0 / np.where(valid, z + self.xi * norm, 1.0)
            xd, yd = self._distort_xy(x * inv, y * inv)  # eq. (2)
            np.multiply(xd, self.fx, out=uv[:, 0])  # eq. (3)
            uv[:, 0] += self.cx
            np.multiply(yd, self.fy, out=uv[:, 1])
            uv[:, 1] += self.cy
        uv[~valid] = 0.0

    def in_image(self, uv: ArrayLike) -> np.ndarray:
        """Whether pixels lie inside the image (centres of border pixels included). Shapes: (..., 2) -> (...)."""
        uv = _pixels(uv)
        return (
            (uv[..., 0] >= -0.5)
            & (uv[..., 0] < self.width - 0.5)
            & (uv[..., 1] >= -0.5)
            & (uv[..., 1] < self.height - 0.5)
        )

    def undistort(self, md: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Invert equation (2) by Newton's method on the 2x2 Jacobian (converges to ~1e-16).

        Shapes: md (..., 2) -> m (..., 2), converged (...) bool.
        """
        md = _pixels(md, "md")
        xd, yd = md[..., 0], md[..., 1]
        x, y = xd.copy(), yd.copy()
        k1, k2, p1, p2 = self.k1, self.k2, self.p1, self.p2
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            for _ in range(_UNDISTORT_ITERS):
                fx_, fy_ = self._distort_xy(x, y)
                ex, ey = fx_ - xd, fy_ - yd
                if not np.any(np.abs(ex) + np.abs(ey) > _UNDISTORT_TOL):
                    break
                r2 = x * x + y * y
                radial = 1.0 + r2 * (k1 + k2 * r2)
                dr = 2.0 * (k1 + 2.0 * k2 * r2)  # d(radial)/dx = dr * x
                j11 = radial + dr * x * x + 2.0 * p1 * y + 6.0 * p2 * x
                j12 = dr * x * y + 2.0 * p1 * x + 2.0 * p2 * y
                j21 = dr * x * y + 2.0 * p1 * x + 2.0 * p2 * y
                j22 = radial + dr * y * y + 6.0 * p1 * y + 2.0 * p2 * x
                det = j11 * j22 - j12 * j21
                x = x - (j22 * ex - j12 * ey) / det
                y = y - (j11 * ey - j21 * ex) / det
            fx_, fy_ = self._distort_xy(x, y)
            err = np.abs(fx_ - xd) + np.abs(fy_ - yd)
            converged = np.isfinite(err) & (err <= 1e-12)
        return np.stack([x, y], axis=-1), converged

    def unproject(self, uv: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Unit rays (camera frame) of raw pixels: undistort, then lift onto the unit sphere.

        A pixel is invalid when the undistortion does not converge or it lies outside the image of the
        model's valid domain (for xi > 1 a disc of radius 1/sqrt(xi^2 - 1) on the normalised plane).

        Shapes: uv (..., 2) -> rays (..., 3) unit float64 (0 where invalid), valid (...) bool.
        """
        uv = _pixels(uv)
        md = np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], axis=-1)
        m, valid = self.undistort(md)
        xm, ym = m[..., 0], m[..., 1]
        r2 = xm * xm + ym * ym
        disc = 1.0 + (1.0 - self.xi * self.xi) * r2
        valid = valid & (disc >= 0)
        # Inverse of eq. (1): p_s = lam * [x_m, y_m, 1] - [0, 0, xi] with |p_s| = 1.
        lam = (self.xi + np.sqrt(np.where(valid, disc, 1.0))) / (1.0 + r2)
        rays = np.stack([lam * xm, lam * ym, lam - self.xi], axis=-1)
        valid = valid & (rays[..., 2] > self.min_zs)
        rays[~valid] = 0.0
        return rays, valid

    def rectify_maps(
        self, target: PinholeCamera, rect_from_cam: ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``cv2.remap`` maps that render this camera's raw image as seen by the pinhole ``target``.

        ``rect_from_cam`` (4x4, rotation only is used: both share the optical centre) rotates camera
        rays into the rectified frame; identity by default. Pixels whose ray this camera cannot image map
        to -1 (outside the source, so ``remap`` fills them with the border value).

        Shapes: -> map_u (H_t, W_t) float32, map_v (H_t, W_t) float32.
        """
        u, v = np.meshgrid(
            np.arange(target.width, dtype=np.float64), np.arange(target.height, dtype=np.float64)
        )
        rays_rect = target.unproject(np.stack([u, v], axis=-1))  # (H, W, 3)
        rect_rot = np.eye(3) if rect_from_cam is None else check_pose(rect_from_cam, "rect_from_cam")[:3, :3]
        rays_cam = rays_rect @ rect_rot  # rows times R = R^T applied: cam_from_rect
        uv, valid = self.project(rays_cam)
        uv[~valid] = -1.0
        return uv[..., 0].astype(np.float32), uv[..., 1].astype(np.float32)

    def scaled(self, factor: float) -> MeiCamera:
        """The same lens imaged at ``factor`` times the resolution (pixel-edge aligned scaling)."""
        if not factor > 0:
            raise ValueError(f"factor: expected > 0, found {factor!r}")
        s = float(factor)
        return dataclasses.replace(
            self,
            fx=self.fx * s,
            fy=self.fy * s,
            cx=(self.cx + 0.5) * s - 0.5,
            cy=(self.cy + 0.5) * s - 0.5,
            width=max(1, round(self.width * s)),
            height=max(1, round(self.height * s)),
        )

    def to_dict(self) -> dict:
        """The ``calib.yaml`` camera entry."""
        return {"model": "mei", **dataclasses.asdict(self)}

    @classmethod
    def from_dict(cls, data: dict, source: str = "camera") -> MeiCamera:
        if isinstance(data, dict) and data.get("model", "mei") != "mei":
            raise ValueError(f"{source}: expected model 'mei', found {data.get('model')!r}")
        return _from_dict(cls, data, source)

    @classmethod
    def mmaud_left(cls) -> MeiCamera:
        """MMAUD's left fisheye (Kalibr omni-radtan, 1280x960), from MMAUD.md."""
        return cls(
            2.94142475,
            1844.98646,
            1845.58033,
            615.02487,
            507.23461,
            -0.358286,
            0.343045,
            -7.97e-5,
            -6.03e-4,
            1280,
            960,
        )

    @classmethod
    def mmaud_right(cls) -> MeiCamera:
        """MMAUD's right fisheye (Kalibr omni-radtan, 1280x960), from MMAUD.md."""
        return cls(
            3.43649419,
            2106.85398,
            2106.85268,
            665.83488,
            509.76882,
            -0.187858,
            1.072678,
            -1.19e-4,
            -2.19e-4,
            1280,
            960,
        )


MMAUD_PRESETS = {"mmaud_left": MeiCamera.mmaud_left, "mmaud_right": MeiCamera.mmaud_right}
