"""One paired sample -> one cache record: rectify, detect, crop, box vector, 3DPCS depth view, ROI points.

:class:`SampleProcessor` holds what is computed once per dataset (rectifiers, detector, the virtual camera)
and turns a :class:`~prinet.data.frames.Sample` into a :class:`Record`, or a :class:`Skip` naming why it
cannot (a corrupt file, no detection, no LiDAR point in the ROI).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from prinet.data.calib import Calib
from prinet.data.files import DataFileError
from prinet.data.frames import IMAGE, Sample
from prinet.geometry.camera import PinholeCamera
from prinet.geometry.se3 import transform_points
from prinet.preprocess.detect import DetectorChoice, TruthDetector, best_box
from prinet.preprocess.rectify import Rectifier
from prinet.preprocess.roi import RoiConfig, box_vector, crop_box, mask_outside_box
from prinet.preprocess.splat import DROP_REASONS, GeoConfig, geometric_tensor

SKIP_REASONS = ("bad_file", "no_detection_left", "no_detection_right", "no_points_in_roi")


@dataclass(frozen=True)
class SampleConfig:
    """Per-sample preprocessing settings (the cache config holds one; see ``prinet.preprocess.cache``).

    - ``roi``: crop boxes and crop size; ``geo``: geometric tensor channels, splat radius R, depth scale.
    - ``depth_view``: ``roi`` renders the depth view with the rectified left camera cropped and scaled to the
      left crop box (no resampling of sparse depth); ``full`` renders the whole rectified frame.
    - ``depth_hw``: (H, W) of the geometric tensor.
    - ``lidars``: cloud folders merged into one cloud (in the LiDAR frame L).
    - ``max_points``: ROI-frustum points kept (nearest-first spread over depth), for the point-cloud baseline
      and for depth signal loss at evaluation.
    - ``require_points``: ``False`` (default) keeps a sample whose cloud has no point in the depth view, with an
      empty depth view and ``n_points = 0`` (its flag): there only the image can localise, and a user asks for
      a position at that instant all the same. ``True`` skips it (counted as ``no_points_in_roi``; caches built
      before the default changed, and ``prinet preprocess --require-points``).
    """

    roi: RoiConfig = RoiConfig()
    geo: GeoConfig = GeoConfig()
    depth_view: Literal["roi", "full"] = "roi"
    depth_hw: tuple[int, int] = (224, 224)
    lidars: tuple[str, ...] = ("livox_avia",)
    max_points: int = 1024
    require_points: bool = False

    def __post_init__(self) -> None:
        if len(self.depth_hw) != 2 or min(self.depth_hw) < 1:
            raise ValueError(f"SampleConfig.depth_hw: expected (H, W) >= 1, found {self.depth_hw}")
        if self.max_points < 1:
            raise ValueError(f"SampleConfig.max_points: expected >= 1, found {self.max_points}")
        if not self.lidars:
            raise ValueError("SampleConfig.lidars: expected at least one cloud folder, found none")


@dataclass
class Record:
    """The cache fields of one sample, one attribute per row of :data:`prinet.fields.FIELDS` (shapes and
    dtypes there), plus the points dropped while splatting (counted in the shard's meta, not stored)."""

    left: np.ndarray  # (3, Hc, Wc) uint8
    right: np.ndarray  # (3, Hc, Wc) uint8
    full_left: np.ndarray  # (3, Hc, Wc) uint8, masked full strategy
    bbox: np.ndarray  # (8,) float32, eq. (6)
    box_px: np.ndarray  # (2, 4) float32, detector boxes left/right, rectified pixels
    view_px: np.ndarray  # (4,) float32, the window the depth view covers, rectified left pixels
    geo: np.ndarray  # (C, Hd, Wd) float16
    points: np.ndarray  # (P, 3) float32, depth-view frustum points, virtual camera frame, zero padded
    n_points: int
    target: np.ndarray  # (3,) float32, NaN when unlabelled
    class_id: int
    t: float
    dropped_points: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class Skip:
    reason: str
    detail: str = ""


def depth_camera(rectified: PinholeCamera, view_px: np.ndarray, depth_hw: tuple[int, int]) -> PinholeCamera:
    """The 3DPCS virtual camera of a sample: the rectified left camera seeing ``view_px`` at ``depth_hw``."""
    return rectified.crop_scale(view_px, depth_hw)


def full_view(camera: PinholeCamera) -> np.ndarray:
    """The window ``[u0, v0, u1, v1]`` of a whole image (its outer pixel edges)."""
    return np.array([-0.5, -0.5, camera.width - 0.5, camera.height - 0.5])


def _chw(image: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(image.transpose(2, 0, 1))  # (3, H, W)


class SampleProcessor:
    """Turns samples of one dataset into records; build once per worker (maps and detector are reused).

    ``detector`` is the truth detector (the simulator's ``bbox/`` files through :class:`TruthDetector`, keyed
    by ``(sequence, t, side)`` so its jitter does not depend on where the data lives) or an ONNX YOLOv7.
    """

    def __init__(self, calib: Calib, config: SampleConfig, detector: DetectorChoice | None = None):
        detector = detector or DetectorChoice()
        self.calib = calib
        self.config = config
        self.is_truth = detector.is_truth
        self.detector = TruthDetector(detector.truth) if self.is_truth else detector.build_onnx()
        self.rectifiers = {
            side: Rectifier(c.camera, c.rectified, c.rect_from_cam)
            for side, c in (("left", calib.left), ("right", calib.right))
        }
        self.rectified = calib.left.rectified  # the virtual camera's full frame
        self.rect_from_lidar = calib.left.rect_from_lidar

    def process(self, sample: Sample) -> Record | Skip:
        cfg = self.config
        try:
            raw_left, raw_right = sample.load_images()
            clouds = [sample.load_cloud(name) for name in cfg.lidars if sample.has(name)]
            label = sample.load_label()
            class_id = sample.load_class()
        except DataFileError as exc:
            return Skip("bad_file", str(exc))
        if raw_left.shape[:2] != tuple(self.calib.image_size):  # the maps would remap it into garbage
            (h, w), (hc, wc) = raw_left.shape[:2], self.calib.image_size
            path = sample.frames[IMAGE].path
            return Skip("bad_file", f"{path}: view size {w}x{h} differs from calib.yaml's {wc}x{hc}")
        # A real detector needs the full rectified views; the truth detector only their size.
        rect_left = None if self.is_truth else self.rectifiers["left"].full(raw_left)
        if self.is_truth:
            try:
                true_boxes = sample.load_bbox()  # (2, 4) left, right, or None
            except DataFileError as exc:
                return Skip("bad_file", str(exc))
        boxes = {}
        for i, (side, raw) in enumerate((("left", raw_left), ("right", raw_right))):
            key = (sample.sequence, round(sample.t, 6), side)
            if self.is_truth:
                true_box = None if true_boxes is None else true_boxes[i]
                found = self.detector.detect(true_box, self.rectified_hw(side), key=key)
            else:
                found = self.detector.detect(rect_left if side == "left" else self.rectifiers[side].full(raw))
            box = best_box(found)
            if box is None:
                return Skip(f"no_detection_{side}")
            boxes[side] = np.asarray(box, np.float64)

        hw = cfg.roi.crop_hw
        crops = {
            side: self.rectifiers[side].crop(raw, crop_box(boxes[side], cfg.roi), hw)
            for side, raw in (("left", raw_left), ("right", raw_right))
        }
        if rect_left is None:
            masked = self.rectifiers["left"].masked_full(raw_left, boxes["left"])
        else:
            masked = mask_outside_box(rect_left, boxes["left"])
        full_left = cv2.resize(masked, (hw[1], hw[0]), interpolation=cv2.INTER_AREA)

        view_px = crop_box(boxes["left"], cfg.roi) if cfg.depth_view == "roi" else full_view(self.rectified)
        cam_v = depth_camera(self.rectified, view_px, cfg.depth_hw)
        pts_lidar = np.concatenate(clouds, axis=0) if clouds else np.zeros((0, 3))
        pts_v = transform_points(self.rect_from_lidar, pts_lidar)  # eq. (7): R^v p + t^v
        geo = geometric_tensor(pts_v, cam_v, cfg.geo, full_camera=self.rectified)
        if cfg.require_points and geo.splat.n_kept == 0:
            return Skip("no_points_in_roi")
        points, n_points = self._frustum_points(pts_v, cam_v)

        rect_hw = (self.rectified.height, self.rectified.width)
        return Record(
            left=_chw(crops["left"]),
            right=_chw(crops["right"]),
            full_left=_chw(full_left),
            bbox=box_vector(boxes["left"], rect_hw),
            box_px=np.stack([boxes["left"], boxes["right"]]).astype(np.float32),
            view_px=view_px.astype(np.float32),
            geo=geo.tensor.astype(np.float16),
            points=points,
            n_points=n_points,
            target=np.full(3, np.nan, np.float32) if label is None else label.astype(np.float32),
            class_id=-1 if class_id is None else int(class_id),
            t=float(sample.t),
            dropped_points={k: geo.splat.dropped[k] for k in DROP_REASONS},
        )

    def rectified_hw(self, side: str) -> tuple[int, int]:
        cam = self.rectifiers[side].rectified
        return (cam.height, cam.width)

    def _frustum_points(self, pts_v: np.ndarray, cam_v: PinholeCamera) -> tuple[np.ndarray, int]:
        """Points imaged by the depth view, at most ``max_points`` spread evenly over depth (deterministic)."""
        uv, valid = cam_v.project(pts_v)
        inside = valid & (uv[:, 0] >= -0.5) & (uv[:, 0] < cam_v.width - 0.5)
        inside &= (uv[:, 1] >= -0.5) & (uv[:, 1] < cam_v.height - 0.5)
        pts = pts_v[inside]
        pts = pts[np.argsort(pts[:, 2], kind="stable")]
        cap = self.config.max_points
        if len(pts) > cap:
            pts = pts[np.linspace(0, len(pts) - 1, cap).round().astype(int)]
        out = np.zeros((cap, 3), np.float32)
        out[: len(pts)] = pts
        return out, len(pts)
