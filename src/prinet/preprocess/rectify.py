"""Rectification: render raw Mei fisheye images as pinhole views (``MeiCamera.rectify_maps`` + ``cv2.remap``).

A :class:`Rectifier` serves one camera. The full rectified view uses maps computed once and reused for
every frame. Crops are rendered straight from the raw image through the crop's own pinhole camera
(``PinholeCamera.crop_scale``), so a 10-pixel drone is resampled once, not twice; when the crop shrinks
the window, it is rendered at an integer multiple and area-averaged down (no aliasing).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import ArrayLike

from prinet.geometry.camera import MeiCamera, PinholeCamera
from prinet.preprocess.roi import box_pixels


def _check_image(raw: np.ndarray, camera: MeiCamera) -> None:
    if not isinstance(raw, np.ndarray) or raw.ndim != 3 or raw.shape[2] != 3 or raw.dtype != np.uint8:
        found = f"{raw.dtype} {raw.shape}" if isinstance(raw, np.ndarray) else type(raw).__name__
        raise ValueError(f"raw image: expected (H, W, 3) uint8, found {found}")
    if raw.shape[:2] != (camera.height, camera.width):
        raise ValueError(
            f"raw image: expected {camera.height}x{camera.width} (the calibration's size), found "
            f"{raw.shape[0]}x{raw.shape[1]}"
        )


class Rectifier:
    """Pinhole views of one Mei camera: the full rectified frame, and crops of it.

    ``rectified`` is the pinhole camera of the full view and ``rect_from_cam`` its rotation relative to the
    raw camera (calib.yaml's ``rectified`` entry).
    """

    def __init__(self, camera: MeiCamera, rectified: PinholeCamera, rect_from_cam: ArrayLike | None = None):
        self.camera = camera
        self.rectified = rectified
        self.rect_from_cam = np.eye(4) if rect_from_cam is None else np.asarray(rect_from_cam, np.float64)
        self._full_maps: tuple[np.ndarray, np.ndarray] | None = None

    def full(self, raw: np.ndarray) -> np.ndarray:
        """The whole rectified view. Shapes: raw (H, W, 3) uint8 -> (H_r, W_r, 3) uint8."""
        _check_image(raw, self.camera)
        map_u, map_v = self._maps()
        return cv2.remap(raw, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def masked_full(self, raw: np.ndarray, box: ArrayLike) -> np.ndarray:
        """``mask_outside_box(self.full(raw), box)``, remapping only the pixels inside ``box``.

        Shapes: raw (H, W, 3) uint8 -> (H_r, W_r, 3) uint8.
        """
        _check_image(raw, self.camera)
        rows, cols = box_pixels(box, self.rectified.hw)
        map_u, map_v = self._maps()
        out = np.zeros((*self.rectified.hw, 3), np.uint8)
        if rows.stop > rows.start and cols.stop > cols.start:
            out[rows, cols] = cv2.remap(
                raw,
                map_u[rows, cols],
                map_v[rows, cols],
                cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
        return out

    def _maps(self) -> tuple[np.ndarray, np.ndarray]:
        if self._full_maps is None:  # once per camera
            self._full_maps = self.camera.rectify_maps(self.rectified, self.rect_from_cam)
        return self._full_maps

    def crop(self, raw: np.ndarray, box: ArrayLike, out_hw: tuple[int, int]) -> np.ndarray:
        """The rectified view inside ``box`` ([u0, v0, u1, v1], rectified pixels) resized to ``out_hw``.

        Shapes: raw (H, W, 3) uint8 -> (H_c, W_c, 3) uint8; what lies outside the raw image is black.
        """
        _check_image(raw, self.camera)
        out_h, out_w = out_hw
        box = np.asarray(box, np.float64)
        shrink = max((box[2] - box[0]) / out_w, (box[3] - box[1]) / out_h)
        factor = max(1, math.ceil(shrink - 1e-9))
        cam = self.rectified.crop_scale(box, (out_h * factor, out_w * factor))
        maps = self.camera.rectify_maps(cam, self.rect_from_cam)
        img = cv2.remap(raw, *maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        if factor > 1:
            img = cv2.resize(img, (out_w, out_h), interpolation=cv2.INTER_AREA)
        return img
