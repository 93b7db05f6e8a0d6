"""The size cue of drone classification: the physical size a box shows at a depth, and the classifier on it.

A flight carries one drone, and the drones differ in size by up to 2.5x; the box (pixels) times the depth
(metres) gives the size. :class:`SizeClassifier` takes the type whose published size is nearest in log scale,
per frame or per flight (the flight's mean log size, where its frames average their noise); on held-out flights
it decides more flights right than the learned class head (docs/accuracy.md, "Classification"), so it is what
``prinet predict`` and ``prinet edge`` decide a flight's class with wherever a frame's depth was measured
(:func:`run_size_classifier`, :mod:`prinet.deploy.instants`).

- :func:`published_size_m`, :func:`angular_size`, :func:`physical_size_m`, :func:`log_size_at`,
  :func:`true_size_m`: the sizes.
- :class:`SizeClassifier`: the rule, its one calibration (``log_scale``) and its spreads (``frame_sd``,
  ``flight_sd``), which give a decision its probability (:meth:`SizeClassifier.posterior`).
- :func:`fit_size_classifier`, :func:`run_size_classifier`: fitted on a run's training flights at their true
  depths; a run keeps its classifier in ``RUN/size_classifier.json``.
- :func:`size_ceiling`: what the size alone tells, given the true depth (``bench/class_ceiling.py``).

Shapes: sizes (N,) metres; ids, groups (N,); bbox (N, 8) box vectors of eq. (6)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from prinet.geometry.camera import PinholeCamera
from prinet.geometry.se3 import transform_points
from prinet.preprocess.cache import Cache
from prinet.storage import read_versioned_json, write_json
from prinet.track import classes as track_classes
from prinet.train.baselines import box_size_px
from prinet.train.classify import TYPES_BY_ID, _classes, _columns, _ids, _mode, class_metrics, majority_class
from prinet.train.data import open_run_cache, part_indices

SIZE_CLASSIFIER_FILE = "size_classifier.json"
FORMAT, VERSION = "prinet-size-classifier", 1
#: The smallest spread (log size) a posterior divides by: an unfitted classifier's decisions are near certain.
MIN_SD = 1e-3


def unpublished(classes) -> list[int]:
    """The class ids of ``classes`` without a published size (``prinet.data.sim.uav.DRONE_TYPES``)."""
    return [c for c in _classes(classes) if c not in TYPES_BY_ID]


def published_size_m(classes) -> np.ndarray:
    """One characteristic size per drone type: ``sqrt(length * width)`` of its published ``size_m``.

    A ground station looks up at the drone, so its box shows the footprint (length x width) more than the
    height; the geometric mean matches :func:`~prinet.train.baselines.box_size_px`'s. Shapes: (C,) -> (C,) m.
    """
    classes = _classes(classes)
    missing = unpublished(classes)
    if missing:
        raise ValueError(
            f"size classifier: class ids {missing} have no published size (prinet.data.sim.uav.DRONE_TYPES "
            f"knows {sorted(TYPES_BY_ID)}); a run with such classes cannot be size-classified"
        )
    return np.asarray([math.sqrt(TYPES_BY_ID[c].size_m[0] * TYPES_BY_ID[c].size_m[1]) for c in classes])


def angular_size(bbox: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """The angle a box spans (rad; pinhole: ``size_px / f``, ``f = sqrt(fx fy)`` as ``box_size_px`` is the
    geometric mean of width and height): times a depth, the size it shows there. Shapes: (N, 8) -> (N,)."""
    return box_size_px(bbox, camera) / math.sqrt(camera.fx * camera.fy)


def physical_size_m(bbox: np.ndarray, depth_m: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """The size a box shows at depth ``depth_m`` (NaN where the depth is).

    Shapes: bbox (N, 8) box vectors of ``camera``, depth_m (N,) rect-frame z -> (N,) m.
    """
    return angular_size(bbox, camera) * np.asarray(depth_m, np.float64)


def log_size_at(angle: np.ndarray, position_lidar: np.ndarray, rect_from_lidar: np.ndarray) -> np.ndarray:
    """The log size (log m) boxes spanning ``angle`` (:func:`angular_size`) show at the depth of positions
    ``position_lidar`` (LiDAR frame; the depth is their rect-frame z); NaN where that is not in front of the
    camera, or the angle is unknown. Shapes: (N,), (N, 3), (4, 4) -> (N,)."""
    depth = transform_points(np.asarray(rect_from_lidar, np.float64), np.asarray(position_lidar, np.float64))[
        :, 2
    ]
    size = np.asarray(angle, np.float64) * depth
    return np.log(np.where(size > 0, size, np.nan))


def true_size_m(cache: Cache, indices: np.ndarray) -> np.ndarray:
    """The size the boxes of samples ``indices`` show at their true depth (:func:`physical_size_m` of the
    labelled rect-frame z). Shapes: (N,) -> (N,) m."""
    rows = cache.read(indices, ("bbox", "target"))
    depth = transform_points(cache.rect_from_lidar, rows["target"].astype(np.float64))[:, 2]
    return physical_size_m(rows["bbox"], depth, cache.rectified_left)


@dataclass
class SizeClassifier:
    """The ``size`` classifier: the type whose published size (:func:`published_size_m`) is nearest in log scale
    to the measured one; ``fallback`` (the majority class) where the size is unknown (NaN: no depth).

    The box holds the propellers and part of the height, so measured sizes run above the published ones by
    a factor the types share (about 1.9 on simulated flights; uncalibrated, most drones would read one type
    larger); :meth:`fit` takes it (``log_scale``, the median of log(measured / published), its one parameter)
    from training boxes at their true depths, so that the depth estimate's error is what the rule measures.
    It also measures how far a size strays from its type's, in log size: ``frame_sd`` within a flight (the
    noise a flight's frames average) and ``flight_sd`` between flights (a flight's own bias, its yaw and
    elevation mix, which they share), for :meth:`posterior`.
    """

    classes: tuple[int, ...]
    fallback: int
    log_scale: float = 0.0
    frame_sd: float = 0.0
    flight_sd: float = 0.0
    calibrated_on: int = 0

    name = "size"

    @property
    def log_sizes(self) -> np.ndarray:
        """Each class's expected log size, measured as :meth:`fit`'s boxes show it. Shapes: (C,)."""
        return np.log(published_size_m(self.classes)) + self.log_scale

    def fit(self, size_m: np.ndarray, true_ids, groups: np.ndarray | None = None) -> SizeClassifier:
        """Fit ``log_scale`` and the spreads on training sizes (m), their classes (-1 and NaN sizes left out)
        and their flights (``None``: each sample its own, so ``frame_sd`` is 0). Shapes: (N,)."""
        size_m, true_ids = np.asarray(size_m, np.float64), _ids(true_ids, "true_ids")
        groups = np.arange(len(size_m)) if groups is None else np.asarray(groups)
        col = _columns(true_ids, self.classes)
        use = (true_ids >= 0) & np.isfinite(size_m) & (size_m > 0)
        if (col[use] == len(self.classes)).any():
            unknown = sorted(set(true_ids[use][col[use] == len(self.classes)].tolist()))
            raise ValueError(
                f"size classifier: training class ids {unknown} are not among {list(self.classes)}"
            )
        if not use.any():
            raise ValueError("size classifier: no training sample with a class id and a size to calibrate on")
        residual = np.log(size_m[use]) - np.log(published_size_m(self.classes))[col[use]]
        self.log_scale = float(np.median(residual))
        residual -= self.log_scale
        _, flight = np.unique(groups[use], return_inverse=True)
        means = np.bincount(flight, residual) / np.bincount(flight)  # (F,) each flight's bias
        self.flight_sd = float(np.sqrt(np.mean(means**2)))
        self.frame_sd = float(np.sqrt(np.mean((residual - means[flight]) ** 2)))
        self.calibrated_on = int(use.sum())
        return self

    def predict(self, size_m: np.ndarray) -> np.ndarray:
        """Class ids of measured sizes (m; NaN: ``fallback``). Shapes: (N,) -> (N,) int64."""
        size_m = np.asarray(size_m, np.float64)
        out = np.full(len(size_m), self.fallback, np.int64)
        known = np.isfinite(size_m) & (size_m > 0)
        dist = np.abs(np.log(size_m[known])[:, None] - self.log_sizes[None])  # (M, C)
        out[known] = np.asarray(self.classes)[dist.argmin(axis=1)]
        return out

    def predict_sequences(self, size_m: np.ndarray, groups: np.ndarray) -> np.ndarray:
        """Every sample given its sequence's class: the class of the sequence's mean log size over its known
        sizes (a flight's frames average their noise there, not in their votes; the size decision of
        :func:`prinet.track.classes.offline`), ``fallback`` for a sequence without one.
        Shapes: size_m (N,) m, groups (N,) -> (N,) int64."""
        size_m = np.asarray(size_m, np.float64)
        votes = np.zeros((len(size_m), len(self.classes)))
        votes[:, self.classes.index(self.fallback)] = 1.0  # what a sequence without a size decides
        log_size = np.log(np.where(size_m > 0, size_m, np.nan))
        index, _ = track_classes.offline(votes, np.asarray(groups), None, log_size, self.posterior)
        return np.asarray(self.classes, np.int64)[index]

    def posterior(self, mean_log_size: np.ndarray, n: np.ndarray) -> np.ndarray:
        """Class probabilities of a flight whose ``n`` frames' mean log size (m) is ``mean_log_size``: a Gaussian
        around each class's log size of variance ``flight_sd^2 + frame_sd^2 / n``, equal priors. Its argmax is
        :meth:`predict`'s class. Shapes: (M,), (M,) -> (M, C) in the order of ``classes``."""
        d = np.asarray(mean_log_size, np.float64)[:, None] - self.log_sizes[None]  # (M, C)
        var = self.flight_sd**2 + self.frame_sd**2 / np.maximum(np.asarray(n, np.float64), 1.0)
        logit = -0.5 * d**2 / np.maximum(var, MIN_SD**2)[:, None]
        p = np.exp(logit - logit.max(axis=1, keepdims=True))
        return p / p.sum(axis=1, keepdims=True)

    def to_dict(self) -> dict:
        return {"size": "sqrt(length * width)", **asdict(self), "classes": list(self.classes)}

    @classmethod
    def from_dict(cls, d: dict, where: str) -> SizeClassifier:
        try:
            out = cls(
                tuple(int(c) for c in d["classes"]),
                int(d["fallback"]),
                *(float(d[k]) for k in ("log_scale", "frame_sd", "flight_sd")),
                int(d["calibrated_on"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: not a size classifier ({type(exc).__name__}: {exc})") from None
        if not all(math.isfinite(v) for v in (out.log_scale, out.frame_sd, out.flight_sd)):
            raise ValueError(f"{where}: log_scale, frame_sd and flight_sd must be finite")
        return out


def fit_size_classifier(cache: Cache, train_indices: np.ndarray, classes) -> SizeClassifier:
    """The :class:`SizeClassifier` of ``classes`` fitted on training samples ``train_indices`` of ``cache`` at
    their true depths, their flights its ``flight_sd``; the majority training class its fallback."""
    train_ids = cache.column("class_id").astype(np.int64)[train_indices]
    fallback = int(majority_class(train_ids, 1)[0])
    size = true_size_m(cache, train_indices)
    return SizeClassifier(_classes(classes), fallback).fit(size, train_ids, cache.sequences[train_indices])


def run_size_classifier(
    run: str | Path, classes, cache: str | Path | None = None, write: bool = True
) -> SizeClassifier:
    """The run's :class:`SizeClassifier` of its class ids ``classes``: ``RUN/size_classifier.json``, or fitted
    now on the run's training flights (of ``cache``, default the run's training cache) and written there."""
    run, classes = Path(run), _classes(classes)
    path = run / SIZE_CLASSIFIER_FILE
    if path.is_file():
        size = SizeClassifier.from_dict(read_versioned_json(path, FORMAT, VERSION), str(path))
        if size.classes != classes:
            raise ValueError(f"{path}: classes {list(size.classes)}, the run's are {list(classes)}")
        return size
    to = "fit the size classifier on the training flights"
    record, found = open_run_cache(run, cache, SIZE_CLASSIFIER_FILE, to)
    size = fit_size_classifier(found, part_indices(found, record.split, "train"), classes)
    if write:
        write_json(path, {"format": FORMAT, "version": VERSION, "source": str(found.root), **size.to_dict()})
    return size


def size_ceiling(log_size: np.ndarray, true_ids, groups: np.ndarray, fit: np.ndarray, classes) -> dict:
    """What the physical size alone tells: one Gaussian per class in log size (a shared variance), fitted on
    the ``fit`` frames, deciding every other frame (the nearest class mean) and every other sequence (its
    frames' mean log size, the nearest class mean: the Bayes decision for independent frames of one variance).
    Fed the size at the *true* depth (``bench/class_ceiling.py``), it is the ceiling of any size cue.

    Returns ``class_log_size`` (by id as str: ``mean``, ``frame_sd`` the spread of single frames, ``flight_sd``
    the spread of the fitted sequences' means, what a flight-level decision cannot average away), ``frame``
    and ``sequences`` (:func:`class_metrics` of the frames and sequences outside ``fit``; None where ``fit``
    holds every frame).

    Shapes: log_size (N,); true_ids (N,) int, every one among ``classes``; groups (N,); fit (N,) bool.
    """
    true_ids, classes = _ids(true_ids, "true_ids"), _classes(classes)
    log_size, groups, fit = np.asarray(log_size, np.float64), np.asarray(groups), np.asarray(fit, bool)
    if not (log_size.shape == groups.shape == fit.shape == true_ids.shape) or not np.isfinite(log_size).all():
        raise ValueError(
            f"size ceiling: expected finite log_size, groups, fit of the shape of true_ids {true_ids.shape}, "
            f"found {log_size.shape}, {groups.shape}, {fit.shape}"
        )
    fitted = {c: fit & (true_ids == c) for c in classes}
    if not all(m.any() for m in fitted.values()):
        raise ValueError(f"size ceiling: every class of {list(classes)} needs a fitted frame")
    mean = np.array([log_size[m].mean() for m in fitted.values()])  # (C,)
    ids = np.asarray(classes)

    def nearest(values: np.ndarray) -> np.ndarray:
        return ids[np.abs(np.asarray(values)[:, None] - mean[None]).argmin(axis=1)]

    def flight_means(sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        names = np.unique(groups[sel])
        rows = [sel & (groups == g) for g in names]
        return np.array([log_size[r].mean() for r in rows]), np.array([_mode(true_ids[r]) for r in rows])

    class_log_size = {}
    for i, (c, m) in enumerate(fitted.items()):
        flights, _ = flight_means(m)
        class_log_size[str(c)] = {
            "mean": float(mean[i]),
            "frame_sd": float(log_size[m].std()),
            "flight_sd": float(flights.std()),
        }
    scored = ~fit
    if not scored.any():
        return {"class_log_size": class_log_size, "frame": None, "sequences": None}
    flights, flight_ids = flight_means(scored)
    return {
        "class_log_size": class_log_size,
        "frame": class_metrics(true_ids[scored], nearest(log_size[scored]), classes),
        "sequences": class_metrics(flight_ids, nearest(flights), classes),
    }


__all__ = [
    "MIN_SD",
    "SIZE_CLASSIFIER_FILE",
    "SizeClassifier",
    "angular_size",
    "fit_size_classifier",
    "log_size_at",
    "physical_size_m",
    "published_size_m",
    "run_size_classifier",
    "size_ceiling",
    "true_size_m",
    "unpublished",
]
