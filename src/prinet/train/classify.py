"""Drone classification scored as ``prinet evaluate`` reports it: metrics, the track decision, the baselines.

- :func:`class_metrics`: accuracy, per-class precision / recall, the confusion matrix and accuracy per range
  bin of one set of per-sample decisions (JSON-ready).
- :func:`sequence_metrics`: the model's per-frame decision beside the track decisions of
  :mod:`prinet.track.classes` (offline and online, scored per frame) and one decision per sequence.
- Baselines, fitted on the run's training samples and scored on the same samples as the model:
  :func:`majority_class` (the most frequent training class everywhere) and :class:`SizeClassifier` (the
  physical size the box and the ``lidar_cluster`` depth give, nearest published size; per flight, the
  flight's mean log size).
- :func:`size_ceiling`: what the size alone tells, given the true depth (``bench/class_ceiling.py``).
- :func:`evaluate_classes`: all of it, the ``classification`` entry of an
  :class:`~prinet.train.records.EvalResult`.

Class ids are those of :data:`prinet.data.sim.uav.DRONE_TYPES`; -1 is an unknown class (a sample without a
class label, or a prediction naming none).

Shapes: ids (N,) int; probs (N, C) per sample, columns in the order of ``classes``; range_m (N,) metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prinet.data.sim.uav import DRONE_TYPES
from prinet.geometry.camera import PinholeCamera
from prinet.geometry.se3 import transform_points
from prinet.preprocess.cache import Cache
from prinet.track import classes as track_classes
from prinet.train.baselines import FALLBACK_REASONS, box_size_px
from prinet.train.metrics import DEFAULT_RANGE_EDGES_M, range_masks

TYPES_BY_ID = {t.class_id: t for t in DRONE_TYPES.values()}


def _ids(values, name: str) -> np.ndarray:
    ids = np.asarray(values)
    if ids.ndim != 1 or (ids.size and not np.issubdtype(ids.dtype, np.integer)):
        raise ValueError(
            f"class metrics: expected {name} of shape (N,) integer, found {ids.dtype} {ids.shape}"
        )
    return ids.astype(np.int64)


def _classes(classes) -> tuple[int, ...]:
    out = tuple(int(c) for c in classes)
    if not out or len(set(out)) != len(out) or min(out) < 0:
        raise ValueError(f"class metrics: expected distinct class ids >= 0, found {list(classes)}")
    return out


def _columns(ids: np.ndarray, classes: tuple[int, ...]) -> np.ndarray:
    """Position of each id in ``classes``, ``len(classes)`` where it is none of them. Shapes: (N,) -> (N,)."""
    match = ids[:, None] == np.asarray(classes)[None]  # (N, C)
    return np.where(match.any(axis=1), match.argmax(axis=1), len(classes))


def _mode(ids: np.ndarray) -> int:
    """The most frequent of ``ids`` (non-empty), the smallest id on a tie."""
    values, counts = np.unique(ids, return_counts=True)
    return int(values[counts.argmax()])


def _ratio(num: int, den: int) -> float | None:
    return num / den if den else None


def range_accuracy(
    correct: np.ndarray, range_m: np.ndarray, edges_m: tuple[float, ...] = DEFAULT_RANGE_EDGES_M
) -> list[dict]:
    """Accuracy of the samples whose true range lies in ``[edges[i], edges[i+1])``, as
    :func:`prinet.train.metrics.range_bins` bins errors: ``{"lo_m", "hi_m", "count", "accuracy"}``, ``hi_m``
    None for an infinite edge, an empty bin's accuracy None. Shapes: correct (N,) bool, range_m (N,) m."""
    return [
        head | {"accuracy": _ratio(int(correct[sel].sum()), head["count"])}
        for head, sel in range_masks(range_m, edges_m)
    ]


def class_metrics(
    true_ids,
    pred_ids,
    classes,
    range_m: np.ndarray | None = None,
    edges_m: tuple[float, ...] = DEFAULT_RANGE_EDGES_M,
) -> dict:
    """Everything reported for one set of class decisions ``pred_ids`` against ``true_ids`` (JSON-ready).

    Samples whose true id is -1 are left out (``unlabelled`` counts them); a prediction naming none of
    ``classes`` (-1: no answer) is wrong. Returns ``count``, ``unlabelled``, ``correct``, ``accuracy``,
    ``classes``, ``per_class`` (by id as str: ``name`` from DRONE_TYPES or None, ``support``, ``predicted``,
    ``precision``, ``recall``), ``confusion`` (C, C) rows true and columns predicted in the order of
    ``classes``, ``no_class`` (C,) the predictions naming none of them per true class, and with ``range_m``
    (the true range of each sample) ``range_bins`` (:func:`range_accuracy`). A ratio over nothing is None.

    Shapes: true_ids, pred_ids (N,) int; range_m (N,) m.
    """
    true_ids, pred_ids, classes = _ids(true_ids, "true_ids"), _ids(pred_ids, "pred_ids"), _classes(classes)
    if pred_ids.shape != true_ids.shape:
        raise ValueError(f"class metrics: {len(pred_ids)} predictions for {len(true_ids)} samples")
    labelled = true_ids >= 0
    unknown = sorted(set(true_ids[labelled].tolist()) - set(classes))
    if unknown:
        raise ValueError(f"class metrics: true class ids {unknown} are not among the classes {list(classes)}")
    rows, cols = _columns(true_ids[labelled], classes), _columns(pred_ids[labelled], classes)
    n_classes = len(classes)
    table = np.zeros((n_classes, n_classes + 1), np.int64)  # last column: no class
    np.add.at(table, (rows, cols), 1)
    correct = rows == cols
    per_class = {
        str(c): {
            "name": TYPES_BY_ID[c].name if c in TYPES_BY_ID else None,
            "support": int(table[i].sum()),
            "predicted": int(table[:, i].sum()),
            "precision": _ratio(int(table[i, i]), int(table[:, i].sum())),
            "recall": _ratio(int(table[i, i]), int(table[i].sum())),
        }
        for i, c in enumerate(classes)
    }
    out = {
        "count": int(labelled.sum()),
        "unlabelled": int((~labelled).sum()),
        "correct": int(correct.sum()),
        "accuracy": _ratio(int(correct.sum()), int(labelled.sum())),
        "classes": list(classes),
        "per_class": per_class,
        "confusion": table[:, :n_classes].tolist(),
        "no_class": table[:, n_classes].tolist(),
    }
    if range_m is not None:
        range_m = np.asarray(range_m, np.float64)
        if range_m.shape != true_ids.shape:
            raise ValueError(
                f"class metrics: expected range_m of shape {true_ids.shape}, found {range_m.shape}"
            )
        out["range_bins"] = range_accuracy(correct, range_m[labelled], edges_m)
    return out


def sequence_metrics(
    true_ids,
    probs: np.ndarray,
    groups: np.ndarray,
    classes,
    range_m: np.ndarray | None = None,
    edges_m: tuple[float, ...] = DEFAULT_RANGE_EDGES_M,
    trusted: np.ndarray | None = None,
) -> dict:
    """The model's class decisions scored per frame and per sequence (``groups``: each frame's sequence, frames
    in time order within one): ``frame`` (each frame's argmax), ``track_offline`` and ``track_online`` (every
    frame given its track's decision, :func:`prinet.track.classes.offline` / ``online``, where the ``trusted``
    frames, those with a LiDAR point, outvote the others), each a
    :func:`class_metrics`, and ``sequences``: the offline decision once per sequence against the sequence's
    class (the most frequent class of its labelled frames; ``mixed`` counts the sequences whose frames disagree).

    Shapes: true_ids (N,); probs (N, C) in the order of ``classes``; groups (N,); range_m (N,) m; trusted (N,).
    """
    true_ids, classes = _ids(true_ids, "true_ids"), _classes(classes)
    probs, groups = np.asarray(probs, np.float64), np.asarray(groups)
    if probs.shape != (len(true_ids), len(classes)):
        raise ValueError(
            f"class metrics: expected probs of shape ({len(true_ids)}, {len(classes)}), found {probs.shape}"
        )
    ids = np.asarray(classes)
    offline = ids[track_classes.offline(probs, groups, trusted)[0]]
    decisions = {
        "frame": ids[probs.argmax(axis=1)],
        "track_offline": offline,
        "track_online": ids[track_classes.online(probs, groups, trusted)[0]],
    }
    out = {k: class_metrics(true_ids, v, classes, range_m, edges_m) for k, v in decisions.items()}
    out["sequences"] = per_sequence(true_ids, offline, groups, classes)
    return out


def per_sequence(true_ids: np.ndarray, decision: np.ndarray, groups: np.ndarray, classes) -> dict:
    """:func:`class_metrics` once per sequence: its class (the most frequent class of its labelled frames)
    against its decision (that of its first frame; a track decision gives all its frames one), and ``mixed``,
    the sequences whose frames disagree. Shapes: true_ids, decision, groups (N,)."""
    seq_true, seq_pred, mixed = [], [], 0
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g)
        known = true_ids[rows][true_ids[rows] >= 0]
        seq_true.append(_mode(known) if len(known) else -1)
        seq_pred.append(int(decision[rows[0]]))
        mixed += int(len(np.unique(known)) > 1)
    return class_metrics(np.asarray(seq_true), np.asarray(seq_pred), classes) | {"mixed": mixed}


def majority_class(train_ids, n: int) -> np.ndarray:
    """The ``majority`` baseline: the most frequent class of the training ids (-1s left out) for each of ``n``
    samples. Shapes: train_ids (M,) -> (n,) int64."""
    train_ids = _ids(train_ids, "train_ids")
    known = train_ids[train_ids >= 0]
    if not len(known):
        raise ValueError("majority class: no training sample carries a class id")
    return np.full(n, _mode(known), np.int64)


def published_size_m(classes) -> np.ndarray:
    """One characteristic size per drone type: ``sqrt(length * width)`` of its published ``size_m``.

    A ground station looks up at the drone, so its box shows the footprint (length x width) more than the
    height; the geometric mean matches :func:`~prinet.train.baselines.box_size_px`'s. Shapes: (C,) -> (C,) m.
    """
    classes = _classes(classes)
    missing = [c for c in classes if c not in TYPES_BY_ID]
    if missing:
        raise ValueError(
            f"size classifier: class ids {missing} have no published size (prinet.data.sim.uav.DRONE_TYPES "
            f"knows {sorted(TYPES_BY_ID)}); a run with such classes cannot be size-classified"
        )
    return np.asarray([math.sqrt(TYPES_BY_ID[c].size_m[0] * TYPES_BY_ID[c].size_m[1]) for c in classes])


def physical_size_m(bbox: np.ndarray, depth_m: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """The size a box shows at depth ``depth_m`` (pinhole: ``size_px * z / f``, ``f = sqrt(fx fy)`` as
    ``box_size_px`` is the geometric mean of width and height; NaN where the depth is).

    Shapes: bbox (N, 8) box vectors of ``camera``, depth_m (N,) rect-frame z -> (N,) m.
    """
    return box_size_px(bbox, camera) * np.asarray(depth_m, np.float64) / math.sqrt(camera.fx * camera.fy)


def true_size_m(cache: Cache, indices: np.ndarray) -> np.ndarray:
    """The size the boxes of samples ``indices`` show at their true depth (:func:`physical_size_m` of the
    labelled rect-frame z). Shapes: (N,) -> (N,) m."""
    rows = cache.read(indices, ("bbox", "target"))
    depth = transform_points(cache.rect_from_lidar, rows["target"].astype(np.float64))[:, 2]
    return physical_size_m(rows["bbox"], depth, cache.rectified_left)


@dataclass
class SizeClassifier:
    """The ``size`` baseline: the type whose published size (:func:`published_size_m`) is nearest in log scale
    to the measured one; ``fallback`` (the majority class) where the size is unknown (NaN: no depth).

    The box holds the propellers and part of the height, so measured sizes run above the published ones by
    a factor the types share (about 1.9 on simulated flights; uncalibrated, most drones would read one type
    larger); :meth:`fit` takes it (``log_scale``, the median of log(measured / published), its one parameter)
    from training boxes at their true depths, so that the depth estimate's error is what the baseline measures.
    """

    classes: tuple[int, ...]
    fallback: int
    log_scale: float = 0.0
    calibrated_on: int = 0

    name = "size"

    def fit(self, size_m: np.ndarray, true_ids) -> SizeClassifier:
        """Fit ``log_scale`` on training sizes (m) and their classes (-1 and NaN sizes left out). Shapes: (N,)."""
        size_m, true_ids = np.asarray(size_m, np.float64), _ids(true_ids, "true_ids")
        published = published_size_m(self.classes)
        col = _columns(true_ids, self.classes)
        use = (true_ids >= 0) & np.isfinite(size_m) & (size_m > 0)
        if (col[use] == len(self.classes)).any():
            unknown = sorted(set(true_ids[use][col[use] == len(self.classes)].tolist()))
            raise ValueError(
                f"size classifier: training class ids {unknown} are not among {list(self.classes)}"
            )
        if not use.any():
            raise ValueError("size classifier: no training sample with a class id and a size to calibrate on")
        self.log_scale = float(np.median(np.log(size_m[use]) - np.log(published[col[use]])))
        self.calibrated_on = int(use.sum())
        return self

    def predict(self, size_m: np.ndarray) -> np.ndarray:
        """Class ids of measured sizes (m; NaN: ``fallback``). Shapes: (N,) -> (N,) int64."""
        size_m = np.asarray(size_m, np.float64)
        log_published = np.log(published_size_m(self.classes)) + self.log_scale  # (C,)
        out = np.full(len(size_m), self.fallback, np.int64)
        known = np.isfinite(size_m) & (size_m > 0)
        dist = np.abs(np.log(size_m[known])[:, None] - log_published[None])  # (M, C)
        out[known] = np.asarray(self.classes)[dist.argmin(axis=1)]
        return out

    def predict_sequences(self, size_m: np.ndarray, groups: np.ndarray) -> np.ndarray:
        """Every sample given its sequence's class: the class of the sequence's mean log size over its known
        sizes (a flight's frames average their noise there, not in their votes), ``fallback`` for a sequence
        without one. Shapes: size_m (N,) m, groups (N,) -> (N,) int64."""
        size_m, groups = np.asarray(size_m, np.float64), np.asarray(groups)
        known = np.isfinite(size_m) & (size_m > 0)
        out = np.full(len(size_m), self.fallback, np.int64)
        for g in np.unique(groups):
            rows, use = groups == g, (groups == g) & known
            if use.any():
                out[rows] = self.predict(np.exp(np.log(size_m[use]).mean(keepdims=True)))[0]
        return out

    def to_dict(self) -> dict:
        return {
            "size": "sqrt(length * width)",
            "log_scale": self.log_scale,
            "calibrated_on": self.calibrated_on,
            "fallback": self.fallback,
        }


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


def evaluate_classes(
    cache: Cache,
    classes: tuple[int, ...],
    train_indices: np.ndarray,
    indices: np.ndarray,
    probs: np.ndarray,
    lidar_cluster_lidar: np.ndarray,
    reason: np.ndarray,
    edges_m: tuple[float, ...] = DEFAULT_RANGE_EDGES_M,
) -> dict | None:
    """The ``classification`` entry of an evaluation of samples ``indices``; None when none carries a class id.

    ``classes`` and :func:`sequence_metrics` of the model's ``probs`` (sequences from the cache, range the true
    range, the samples with a LiDAR point left under this evaluation's interference trusted), and
    ``baselines``: ``majority`` and ``size`` (:class:`SizeClassifier` on the depth of the ``lidar_cluster``
    positions ``lidar_cluster_lidar``; where it fell back to ``box_fit``, ``reason`` >= 0, the
    depth came from the box size itself, so the size classifier answers the majority class and ``no_depth``
    counts those evaluated samples), each a :func:`class_metrics` on the same samples; ``size`` also holds its
    flight decision (:meth:`SizeClassifier.predict_sequences`) as ``track_offline`` and ``sequences``.

    Shapes: indices (N,); probs (N, C) in the order of ``classes``; lidar_cluster_lidar (N, 3) LiDAR frame;
    reason (N,) the fallback index of :func:`~prinet.train.baselines.predict_baselines`.
    """
    class_id = cache.column("class_id").astype(np.int64)
    true = class_id[indices]
    if not (true >= 0).any():
        return None
    target = cache.target[indices].astype(np.float64)
    range_m = np.linalg.norm(target, axis=1)
    seqs = cache.sequences[indices].astype(str)
    order = np.lexsort((cache.t[indices], seqs))  # time order within each sequence, for the online decision
    seen = np.asarray(reason) != FALLBACK_REASONS.index("no_points")  # a point left under this interference
    model = sequence_metrics(
        true[order], probs[order], seqs[order], classes, range_m[order], edges_m, seen[order]
    )
    train_ids = class_id[train_indices]
    majority = majority_class(train_ids, len(indices))
    camera, rect_from_lidar = cache.rectified_left, cache.rect_from_lidar
    size = SizeClassifier(classes, int(majority[0])).fit(true_size_m(cache, train_indices), train_ids)
    no_depth = np.asarray(reason) >= 0
    depth_m = np.where(no_depth, np.nan, transform_points(rect_from_lidar, lidar_cluster_lidar)[:, 2])
    measured = physical_size_m(cache.read(indices, ("bbox",))["bbox"], depth_m, camera)
    flight = size.predict_sequences(measured, seqs)
    baselines = {
        "majority": class_metrics(true, majority, classes, range_m, edges_m),
        "size": class_metrics(true, size.predict(measured), classes, range_m, edges_m)
        | {
            "no_depth": int(no_depth.sum()),
            "params": size.to_dict(),
            "track_offline": class_metrics(true, flight, classes, range_m, edges_m),
            "sequences": per_sequence(true, flight, seqs, classes),
        },
    }
    return {"classes": list(classes), **model, "baselines": baselines}


def format_confusion(metrics: dict) -> str:
    """The confusion matrix of a :func:`class_metrics` result as text (rows true, columns predicted; a ``none``
    column where some answer named no class)."""
    names = [v["name"] or k for k, v in metrics["per_class"].items()]
    corner = "true \\ predicted"
    label, cell = max(len(corner), *map(len, names)) + 1, max(6, *map(len, names)) + 1
    extra = any(metrics["no_class"])
    lines = [
        corner.ljust(label) + "".join(n.rjust(cell) for n in names) + ("none".rjust(cell) if extra else "")
    ]
    for name, row, none in zip(names, metrics["confusion"], metrics["no_class"]):
        cells = "".join(str(v).rjust(cell) for v in row) + (str(none).rjust(cell) if extra else "")
        lines.append(name.ljust(label) + cells)
    return "\n".join(lines)


__all__ = [
    "SizeClassifier",
    "class_metrics",
    "evaluate_classes",
    "format_confusion",
    "majority_class",
    "per_sequence",
    "physical_size_m",
    "published_size_m",
    "range_accuracy",
    "sequence_metrics",
    "size_ceiling",
    "true_size_m",
]
