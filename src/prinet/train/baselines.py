"""Geometric baselines: the floor a model's own inputs allow, estimated without a network.

Both read only what a :class:`~prinet.models.Batch` carries (the box vector, the depth view's points), are
fitted on the run's training samples, and predict positions in the LiDAR frame, so :mod:`prinet.train.evaluate`
scores them on the same test samples, under the same interference, with the same metrics as the networks.

- :class:`BoxFit` (``box_fit``): bearing from the ray through the box centre, depth from the box size,
  ``log(z) = a + b * log(size_px)`` fitted by least squares (a pinhole images a drone of one size at depth z
  at ``f * size / z`` pixels, so ``b`` is -1 for one drone type and flatter for a mix).
- :class:`LidarCluster` (``lidar_cluster``): the nearest compact cluster of the depth view's LiDAR points
  (single linkage at ``link_m``, extent at most ``max_extent_m``): its coordinate-wise median, pushed along its
  ray by the median range offset of the training samples (the LiDAR sees the near surface, the label is the
  centre), back to the LiDAR frame. The approach of the UG2+ 2024 winning entry (LiDAR clustering + image
  classification). With no point left, or no compact cluster, it falls back to ``box_fit`` and counts why.

Frames: the cached points are in the rectified left camera frame ("rect"; the depth view is a crop of that
camera, so it shares the frame); ``rect_from_lidar`` takes LiDAR-frame positions there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage

from prinet.geometry.camera import PinholeCamera
from prinet.geometry.se3 import invert, transform_points
from prinet.preprocess.cache import Cache
from prinet.preprocess.dataset import CacheDataset, NoiseConfig
from prinet.train.metrics import localization_metrics

BASELINES = ("lidar_cluster", "box_fit")
FALLBACK_REASONS = ("no_points", "no_compact_cluster")


def box_rays(bbox: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """Unit rays (rect frame) through the box centres of box vectors ``bbox`` (eq. (6), divided by image size).

    Shapes: bbox (N, 8) -> (N, 3).
    """
    uv = np.asarray(bbox, np.float64)[:, 4:6] * (camera.width, camera.height)  # (N, 2) box centre, pixels
    rays = camera.unproject(uv)  # (N, 3), z = 1
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def box_size_px(bbox: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """Geometric mean of box width and height in pixels (at least 1e-3). Shapes: (N, 8) -> (N,)."""
    bbox = np.asarray(bbox, np.float64)
    w, h = bbox[:, 6] * camera.width, bbox[:, 7] * camera.height
    return np.maximum(np.sqrt(np.abs(w * h)), 1e-3)


@dataclass
class BoxFit:
    """``box_fit``: range from the box size (log-log least squares), bearing from the box centre's ray."""

    camera: PinholeCamera
    rect_from_lidar: np.ndarray
    coef: np.ndarray = field(default_factory=lambda: np.zeros(2))  # (a, b) of log z = a + b log s

    name = "box_fit"

    def fit(self, bbox: np.ndarray, target_lidar: np.ndarray) -> BoxFit:
        """Fit on training boxes and their true positions. Shapes: bbox (N, 8), target_lidar (N, 3)."""
        if len(bbox) < 2:
            raise ValueError(f"box_fit: needs at least 2 training samples, found {len(bbox)}")
        depth_m = transform_points(self.rect_from_lidar, target_lidar)[:, 2]
        if not (depth_m > 0).all():
            raise ValueError("box_fit: every training target must lie in front of the rectified camera")
        design = np.stack([np.ones(len(bbox)), np.log(box_size_px(bbox, self.camera))], axis=1)  # (N, 2)
        self.coef = np.linalg.lstsq(design, np.log(depth_m), rcond=None)[0]
        return self

    def predict(self, bbox: np.ndarray) -> np.ndarray:
        """Positions in the LiDAR frame. Shapes: (N, 8) -> (N, 3)."""
        a, b = self.coef
        depth_m = np.exp(a + b * np.log(box_size_px(bbox, self.camera)))  # (N,)
        uv = np.asarray(bbox, np.float64)[:, 4:6] * (self.camera.width, self.camera.height)  # box centres
        return transform_points(invert(self.rect_from_lidar), self.camera.unproject(uv, depth_m))

    def to_dict(self) -> dict:
        return {"log_depth_intercept": float(self.coef[0]), "log_depth_slope": float(self.coef[1])}


def nearest_compact_cluster(points: np.ndarray, link_m: float, max_extent_m: float) -> np.ndarray | None:
    """The points of the nearest cluster (single linkage at ``link_m``) no wider than ``max_extent_m``.

    Clusters are ordered by their nearest point's range; ``None`` when no cluster is compact.
    Shapes: points (N, 3), N >= 1 -> (M, 3).
    """
    if len(points) == 1:
        return points
    labels = fcluster(linkage(points, method="single"), t=link_m, criterion="distance")
    range_m = np.linalg.norm(points, axis=1)
    best, best_range = None, np.inf
    for label in np.unique(labels):
        members = points[labels == label]
        extent = np.linalg.norm(members.max(axis=0) - members.min(axis=0))  # box diagonal
        near = range_m[labels == label].min()
        if extent <= max_extent_m and near < best_range:
            best, best_range = members, near
    return best


@dataclass
class LidarCluster:
    """``lidar_cluster``: nearest compact LiDAR cluster of the depth view; ``box_fit`` where none is left."""

    fallback: BoxFit
    link_m: float = 0.5
    max_extent_m: float = 2.0
    range_offset_m: float = 0.0

    name = "lidar_cluster"

    @property
    def rect_from_lidar(self) -> np.ndarray:
        return self.fallback.rect_from_lidar

    def cluster_centres(self, points: np.ndarray, n_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Median of each sample's nearest compact cluster (rect frame, NaN where none) and the fallback
        reason index (-1: a cluster was found). Shapes: points (N, P, 3), n_points (N,) -> (N, 3), (N,)."""
        centres = np.full((len(points), 3), np.nan)
        reason = np.full(len(points), -1, np.int64)
        for i, (pts, n) in enumerate(zip(points, n_points)):
            pts = np.asarray(pts[: int(n)], np.float64)
            pts = pts[np.isfinite(pts).all(axis=1)]
            if len(pts) == 0:
                reason[i] = FALLBACK_REASONS.index("no_points")
                continue
            members = nearest_compact_cluster(pts, self.link_m, self.max_extent_m)
            if members is None:
                reason[i] = FALLBACK_REASONS.index("no_compact_cluster")
                continue
            centres[i] = np.median(members, axis=0)
        return centres, reason

    def fit(
        self, points: np.ndarray, n_points: np.ndarray, bbox: np.ndarray, target_lidar: np.ndarray
    ) -> LidarCluster:
        """Fit the fallback and the range offset (median over training samples with a cluster)."""
        self.fallback.fit(bbox, target_lidar)
        centres, reason = self.cluster_centres(points, n_points)
        found = reason < 0
        if found.any():
            true_range = np.linalg.norm(transform_points(self.rect_from_lidar, target_lidar[found]), axis=1)
            self.range_offset_m = float(np.median(true_range - np.linalg.norm(centres[found], axis=1)))
        return self

    def predict(
        self, points: np.ndarray, n_points: np.ndarray, bbox: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Positions in the LiDAR frame and the fallback reason index per sample (-1: none).

        Shapes: points (N, P, 3) rect frame, n_points (N,), bbox (N, 8) -> (N, 3), (N,).
        """
        centres, reason = self.cluster_centres(points, n_points)
        found = reason < 0
        pred = self.fallback.predict(bbox)
        if found.any():
            c = centres[found]
            norm = np.linalg.norm(c, axis=1, keepdims=True)
            pos_rect = c * (norm + self.range_offset_m) / norm
            pred[found] = transform_points(invert(self.rect_from_lidar), pos_rect)
        return pred, reason

    def to_dict(self) -> dict:
        return {
            "link_m": self.link_m,
            "max_extent_m": self.max_extent_m,
            "range_offset_m": self.range_offset_m,
            "fallback": self.fallback.to_dict(),
        }


def fit_baselines(cache: Cache, train_indices: np.ndarray) -> LidarCluster:
    """``lidar_cluster`` (holding its ``box_fit`` fallback) fitted on the training samples of ``cache``."""
    fields = cache.read(train_indices, ("points", "n_points", "bbox", "target"))  # no images
    target = fields["target"].astype(np.float64)
    box = BoxFit(cache.rectified_left, cache.rect_from_lidar)
    return LidarCluster(box).fit(fields["points"], fields["n_points"], fields["bbox"], target)


def predict_baselines(
    cluster: LidarCluster, cache: Cache, indices: np.ndarray, noise: NoiseConfig, batch_size: int = 256
) -> dict[str, np.ndarray]:
    """Both baselines' positions for samples ``indices`` read through :class:`CacheDataset` (so LiDAR signal
    loss drops the very points the networks lose). Returns ``lidar_cluster``, ``box_fit`` (N, 3), ``reason``
    (N,) fallback index and ``n_points`` (N,) points left per sample."""
    data = CacheDataset(cache, indices, noise=noise)
    parts: dict[str, list[np.ndarray]] = {"lidar_cluster": [], "box_fit": [], "reason": [], "n_points": []}
    for start in range(0, len(data), batch_size):
        batch = data.__getitems__(list(range(start, min(start + batch_size, len(data)))))
        bbox, points, n_points = batch.bbox.numpy(), batch.points.numpy(), batch.n_points.numpy()
        pred, reason = cluster.predict(points, n_points, bbox)
        for key, value in (
            ("lidar_cluster", pred),
            ("box_fit", cluster.fallback.predict(bbox)),
            ("reason", reason),
            ("n_points", n_points),
        ):
            parts[key].append(value)
    return {
        k: np.concatenate(v) if v else np.zeros((0, 3) if k in BASELINES else (0,)) for k, v in parts.items()
    }


def evaluate_baselines(
    cache: Cache,
    train_indices: np.ndarray,
    indices: np.ndarray,
    noise: NoiseConfig,
    edges_m: tuple[float, ...],
) -> tuple[dict, np.ndarray]:
    """The ``baselines`` entry of an evaluation, and the points left per evaluated sample (N,)."""
    cluster = fit_baselines(cache, train_indices)
    pred = predict_baselines(cluster, cache, indices, noise)
    target = cache.target[indices].astype(np.float64)
    fallbacks = {r: int((pred["reason"] == i).sum()) for i, r in enumerate(FALLBACK_REASONS)}
    result = {
        "lidar_cluster": {
            "metrics": localization_metrics(pred["lidar_cluster"], target, edges_m),
            "fallbacks": fallbacks,
            "fallback_total": int(sum(fallbacks.values())),
            "params": cluster.to_dict(),
        },
        "box_fit": {
            "metrics": localization_metrics(pred["box_fit"], target, edges_m),
            "params": cluster.fallback.to_dict(),
        },
    }
    return result, pred
