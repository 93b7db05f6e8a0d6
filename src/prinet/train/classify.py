"""Drone classification scored as ``prinet evaluate`` reports it: the metrics and the track decision.

- :func:`class_metrics`: accuracy, per-class precision / recall, the confusion matrix and accuracy per range
  bin of one set of per-sample decisions (JSON-ready).
- :func:`sequence_metrics`: the model's per-frame decision beside the track decisions of
  :mod:`prinet.track.classes` (offline and online, scored per frame) and one decision per sequence.
- :func:`majority_class`: the baseline of the most frequent training class everywhere; the size cue and its
  classifier are :mod:`prinet.train.size_class`, the classification entry of an evaluation
  :func:`prinet.train.evaluate.evaluate_classes`.

Class ids are those of :data:`prinet.data.sim.uav.DRONE_TYPES`; -1 is an unknown class (a sample without a
class label, or a prediction naming none).

Shapes: ids (N,) int; probs (N, C) per sample, columns in the order of ``classes``; range_m (N,) metres.
"""

from __future__ import annotations

import numpy as np

from prinet.data.sim.uav import DRONE_TYPES
from prinet.track import classes as track_classes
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
    log_size: np.ndarray | None = None,
    posterior: track_classes.Posterior | None = None,
    appearance: track_classes.Appearance | np.ndarray | None = None,
) -> dict:
    """The class decisions scored per frame and per sequence (``groups``: each frame's sequence, frames in time
    order within one): ``frame`` (:func:`prinet.track.classes.per_frame`), ``track_offline`` and
    ``track_online`` (every frame given its track's decision, :func:`prinet.track.classes.offline` /
    ``online``, where the ``trusted`` frames, those with a LiDAR point, outvote the others; with ``log_size``
    and ``posterior``, their size decides; times the crop classifier's ``appearance`` where given), each a
    :func:`class_metrics`, and ``sequences``: the offline
    decision once per sequence against the sequence's class (the most frequent class of its labelled frames;
    ``mixed`` counts the sequences whose frames disagree).

    Shapes: true_ids (N,); probs (N, C) in the order of ``classes``, appearance of N (an Appearance, or its
    probabilities (N, C)); groups (N,); range_m (N,) m;
    trusted (N,); log_size (N,) log m.
    """
    true_ids, classes = _ids(true_ids, "true_ids"), _classes(classes)
    probs, groups = np.asarray(probs, np.float64), np.asarray(groups)
    if probs.shape != (len(true_ids), len(classes)):
        raise ValueError(
            f"class metrics: expected probs of shape ({len(true_ids)}, {len(classes)}), found {probs.shape}"
        )
    ids, size = np.asarray(classes), (log_size, posterior, appearance)
    offline = ids[track_classes.offline(probs, groups, trusted, *size)[0]]
    decisions = {
        "frame": ids[track_classes.per_frame(probs, trusted, *size)[0]],
        "track_offline": offline,
        "track_online": ids[track_classes.online(probs, groups, trusted, *size)[0]],
    }
    out = {k: class_metrics(true_ids, v, classes, range_m, edges_m) for k, v in decisions.items()}
    out["sequences"] = per_sequence(true_ids, offline, groups, classes)
    return out


def per_sequence(true_ids: np.ndarray, decision: np.ndarray, groups: np.ndarray, classes) -> dict:
    """:func:`class_metrics` once per sequence: its class (the most frequent class of its labelled frames)
    against its decision (the most frequent of its frames'; a track decision gives all its frames one), and
    ``mixed``, the sequences whose frames disagree. Shapes: true_ids, decision, groups (N,)."""
    seq_true, seq_pred, mixed = [], [], 0
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g)
        known = true_ids[rows][true_ids[rows] >= 0]
        seq_true.append(_mode(known) if len(known) else -1)
        seq_pred.append(_mode(np.asarray(decision)[rows]))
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
    "TYPES_BY_ID",
    "class_metrics",
    "format_confusion",
    "majority_class",
    "per_sequence",
    "range_accuracy",
    "sequence_metrics",
]
