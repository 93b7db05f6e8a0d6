"""Target spaces: the coordinates a network regresses, and the way back to positions in the LiDAR frame.

The paper regresses the UAV position in the LiDAR frame directly (``lidar``). That position is a product of a
bearing and a distance, and a network that must learn the product from a depth map and a box spends most of its
steps on it. ``ray`` regresses ``(dx, dy, z)`` in the rect frame (the rectified left camera): ``z`` the UAV's
depth, and ``dx, dy`` its lateral offset (metres) from the ray through the detector box centre at that depth,
so ``p_rect = (dx + z * kx, dy + z * ky, z)`` with ``(kx, ky) = ((u_c - cx) / fx, (v_c - cy) / fy)``. There
the position is about ``(0, 0, z)``, and ``z`` is exactly what both modalities measure: the depth view holds
camera depth (not range, which would need a product with the pixel's bearing again), and a pinhole images a
drone at ``f * size / z`` pixels. The model, its losses and its residual structure are unchanged; only the
coordinates of its output differ, and the map back (:meth:`TargetSpace.decode`, linear given the box) needs
nothing but the box vector the edge already has.

Both spaces standardise with training statistics: ``lidar`` per axis (as before), ``ray`` with the per-axis
mean and one common scale (the depth's std), so its loss weighs a metre alike on every axis.

Shapes: positions and outputs (B, 3); bbox (B, 8) (eq. (6), divided by the rectified image size).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from prinet.geometry.camera import PinholeCamera

TargetKind = Literal["lidar", "ray"]
TARGET_SPACES = ("lidar", "ray")


def box_slopes(bbox: Tensor, camera: Tensor) -> Tensor:
    """``(x/z, y/z)`` of the ray through each box centre (rect frame, the rectified left camera).

    ``camera`` is ``(fx, fy, cx, cy, width, height)``. Shapes: bbox (B, 8), camera (6,) -> (B, 2).
    """
    fx, fy, cx, cy, width, height = camera.unbind()
    return torch.stack([(bbox[:, 4] * width - cx) / fx, (bbox[:, 5] * height - cy) / fy], dim=1)


@dataclass(frozen=True)
class TargetSpace:
    """What the network regresses (``kind``), its standardisation, and the geometry ``ray`` needs.

    ``mean``, ``std``: statistics of the training targets in this space (metres). ``rect_from_lidar`` (4x4,
    row-major) and ``camera`` (fx, fy, cx, cy, width, height) are those of the rectified left camera.
    """

    kind: TargetKind
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    rect_from_lidar: tuple[float, ...] = tuple(np.eye(4).ravel())
    camera: tuple[float, ...] = (1.0, 1.0, 0.0, 0.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        if self.kind not in TARGET_SPACES:
            raise ValueError(f"target space: expected one of {list(TARGET_SPACES)}, found {self.kind!r}")
        if len(self.mean) != 3 or len(self.std) != 3 or not all(s > 0 for s in self.std):
            raise ValueError(
                f"target space: expected 3 means and 3 positive stds, found {self.mean}, {self.std}"
            )
        if len(self.rect_from_lidar) != 16 or len(self.camera) != 6:
            raise ValueError("target space: rect_from_lidar needs 16 values and camera 6")

    @classmethod
    def fit(
        cls,
        kind: TargetKind,
        target_lidar: np.ndarray,
        bbox: np.ndarray,
        camera: PinholeCamera,
        rect_from_lidar: np.ndarray,
    ) -> TargetSpace:
        """The space of kind ``kind`` standardised with training targets ``target_lidar`` (N, 3) and boxes (N, 8)."""
        geometry = {
            "rect_from_lidar": tuple(float(x) for x in np.asarray(rect_from_lidar, np.float64).ravel()),
            "camera": (camera.fx, camera.fy, camera.cx, camera.cy, float(camera.width), float(camera.height)),
        }
        unit = cls(kind, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), **geometry)
        y = unit.encode(
            torch.as_tensor(target_lidar, dtype=torch.float64), torch.as_tensor(bbox, dtype=torch.float64)
        )
        mean = y.mean(dim=0)
        std = y.std(dim=0, unbiased=False)
        std = torch.where(std > 1e-6, std, torch.ones_like(std))  # a constant axis gets std 1, not 0
        if kind == "ray":
            std = std[2].expand(3)  # one scale (the depth's): a metre weighs alike on every axis
        return cls(kind, tuple(mean.tolist()), tuple(std.tolist()), **geometry)

    def _tensors(self, like: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        kw = {"dtype": like.dtype, "device": like.device}
        pose = torch.tensor(self.rect_from_lidar, **kw).view(4, 4)
        return (
            torch.tensor(self.mean, **kw),
            torch.tensor(self.std, **kw),
            pose,
            torch.tensor(self.camera, **kw),
        )

    def encode(self, pos_lidar: Tensor, bbox: Tensor) -> Tensor:
        """Standardised coordinates of LiDAR-frame positions. Shapes: (B, 3), (B, 8) -> (B, 3)."""
        mean, std, pose, camera = self._tensors(pos_lidar)
        y = pos_lidar
        if self.kind == "ray":
            pos_rect = pos_lidar @ pose[:3, :3].T + pose[:3, 3]  # (B, 3)
            slopes = box_slopes(bbox.to(pos_lidar.dtype), camera)  # (B, 2)
            on_ray = pos_rect[:, 2:] * slopes  # the box ray at the UAV's depth
            y = torch.cat([pos_rect[:, :2] - on_ray, pos_rect[:, 2:]], dim=1)  # (offset x, offset y, z)
        return (y - mean) / std

    def decode(self, y: Tensor, bbox: Tensor) -> Tensor:
        """LiDAR-frame positions (metres) of standardised outputs ``y``. Shapes: (B, 3), (B, 8) -> (B, 3)."""
        mean, std, pose, camera = self._tensors(y)
        pos = y * std + mean
        if self.kind == "ray":
            on_ray = pos[:, 2:] * box_slopes(bbox.to(y.dtype), camera)  # (B, 2)
            pos_rect = torch.cat([pos[:, :2] + on_ray, pos[:, 2:]], dim=1)  # (B, 3)
            pos = (pos_rect - pose[:3, 3]) @ pose[:3, :3]  # R^T (p - t)
        return pos
