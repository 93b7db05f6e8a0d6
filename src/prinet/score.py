"""Scoring a results CSV the way the challenge does: against every label, not only the frames a model answered.

A label is *answered* when the results hold a row of its sequence at its time (within
:data:`~prinet.deploy.instants.SAME_INSTANT_S`). The headline is over every label: an unanswered label takes the
sequence's answer nearest in time (what a scorer that interpolates nothing meets; ``nearest_filled``), and a
sequence with no answer at all is counted as uncovered and left out of the RMSE (its count says so). Beside it:
the answered labels alone, the labels a frame answered (``source == frame`` in the side file), by gap to the
nearest frame and by true range, and per sequence the errors over time.

Where the results carry a ``Classification`` and the labels a class, the class is scored over every label the
same way (:func:`prinet.train.classify.class_metrics`): an unanswered label takes the class of the same nearest
answer, and a blank class, or a sequence without any answer, counts as wrong (``blank`` and ``uncovered`` count
them).

Shapes: positions (N, 3) m; times (N,) s
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prinet.data.results import ResultRow
from prinet.deploy.instants import Answers, nearest, same_instant
from prinet.train.classify import class_metrics, format_confusion, per_sequence
from prinet.train.metrics import DEFAULT_RANGE_EDGES_M, localization_metrics

GAP_EDGES_S = (0.0, 0.5, 1.0, 3.0, float("inf"))


@dataclass(frozen=True)
class Labels:
    """The truth of one sequence: label times (M,), positions (M, 3) and class ids (M,) (-1 where a label has
    none; ``None``: the sequence carries no class)."""

    t: np.ndarray
    position: np.ndarray
    class_id: np.ndarray | None = None


def labels_of_dataset(ds, names: list[str] | None = None) -> dict[str, Labels]:
    """Every label of the sequences of dataset ``ds`` (``names``: only these folder names) that carry labels, with
    the class of the ``class/<ts>.npy`` file at each label's instant where the sequence has a ``class/`` folder."""
    from prinet.data.frames import CLASS, LABEL

    out = {}
    for seq in ds.sequences():
        if (names is not None and seq.name not in names) or not seq.has_labels:
            continue
        frames = seq.frames(LABEL)
        t = np.asarray([f.t for f in frames], np.float64)
        pos = np.asarray([np.asarray(f.load(), np.float64).reshape(3) for f in frames]).reshape(-1, 3)
        class_id = None
        if CLASS in seq.modalities:
            cls = seq.frames(CLASS)
            at = same_instant(np.asarray([f.t for f in cls], np.float64), t)
            ids = np.asarray([f.load() for f in cls] + [-1], np.int64)  # index -1: no class file then
            class_id = ids[at]
        out[seq.name] = Labels(t, pos, class_id)
    return out


def labels_of_rows(rows: list[ResultRow], where: str) -> dict[str, Labels]:
    """Labels from a withheld-label CSV (``Sequence, Timestamp, Position[, Classification]``); every row needs a
    position, a blank class is unknown (-1), and a file without any class gives labels without classes."""
    grouped: dict[str, list[tuple[float, tuple, int]]] = {}
    for i, r in enumerate(rows, start=2):
        if r.position is None:
            raise ValueError(f"{where}:{i}: no Position (a labels file needs one on every row)")
        cls = -1 if r.classification is None else r.classification
        grouped.setdefault(r.sequence, []).append((r.timestamp, r.position, cls))
    with_classes = any(r.classification is not None for r in rows)
    out = {}
    for name, items in grouped.items():
        items.sort(key=lambda x: x[0])
        t, pos, cls = (np.asarray(v) for v in zip(*items))
        out[name] = Labels(t, pos.astype(np.float64), cls.astype(np.int64) if with_classes else None)
    return out


def score_results(
    rows: list[ResultRow],
    labels: dict[str, Labels],
    detail: Answers | None = None,
    range_edges_m: tuple[float, ...] = DEFAULT_RANGE_EDGES_M,
    where: str = "results",
) -> dict:
    """The scores of results ``rows`` against ``labels`` (sequence name -> :class:`Labels`); ``detail`` (the side
    file) adds the frame-answered part and the gap bins. Rows of a sequence without labels are ignored (counted).
    """
    seen: dict[tuple[str, float], int] = {}
    by_seq: dict[str, list[ResultRow]] = {}
    for i, r in enumerate(rows, start=2):
        if r.position is None:
            raise ValueError(f"{where}:{i}: no Position ({r.sequence} @ {r.timestamp!r})")
        key = (r.sequence, r.timestamp)
        if key in seen:
            raise ValueError(f"{where}:{i}: duplicate of row {seen[key]} ({r.sequence} @ {r.timestamp!r})")
        seen[key] = i
        by_seq.setdefault(r.sequence, []).append(r)
    det = _detail_index(detail)
    all_pred, all_true, answered, frame_answered, gaps, per_seq = [], [], [], [], [], {}
    # per sequence: true ids, answered ids, range, covered, name
    class_parts: list[tuple[np.ndarray, ...]] = []
    uncovered = 0
    for name, lab in labels.items():
        seq_rows = sorted(by_seq.get(name, []), key=lambda r: r.timestamp)
        t_rows = np.asarray([r.timestamp for r in seq_rows], np.float64)
        pos_rows = np.asarray([r.position for r in seq_rows], np.float64).reshape(-1, 3)
        at = same_instant(t_rows, lab.t)
        filled = np.where(at >= 0, at, nearest(t_rows, lab.t)) if len(t_rows) else np.zeros(0, np.int64)
        if lab.class_id is not None:
            cls_rows = np.asarray([-1 if r.classification is None else r.classification for r in seq_rows])
            answer = cls_rows.astype(np.int64)[filled] if len(t_rows) else np.full(len(lab.t), -1)
            covered = np.full(len(lab.t), len(t_rows) > 0)
            rng = np.linalg.norm(lab.position, axis=1)
            class_parts.append((lab.class_id, answer, rng, covered, np.full(len(lab.t), name, object)))
        if not len(t_rows):
            uncovered += len(lab.t)
            per_seq[name] = {"labels": int(len(lab.t)), "answered": 0}
            continue
        pred = pos_rows[filled]
        src, gap = _lookup(det, name, lab.t)
        all_pred.append(pred)
        all_true.append(lab.position)
        answered.append(at >= 0)
        frame_answered.append((at >= 0) & (src == "frame"))
        gaps.append(gap)
        err = pred - lab.position
        per_seq[name] = {
            "labels": int(len(lab.t)),
            "answered": int((at >= 0).sum()),
            "rmse_mean_m": float(np.mean(np.sqrt(np.mean(err**2, axis=0)))),
            "t": lab.t.tolist(),
            "error_m": np.linalg.norm(err, axis=1).tolist(),
        }
    n_labels = sum(len(lab.t) for lab in labels.values())
    out = {
        "labels": int(n_labels),
        "answered": int(sum(a.sum() for a in answered)),
        "uncovered_labels": int(uncovered),
        "rows_without_labels": int(sum(len(v) for k, v in by_seq.items() if k not in labels)),
    }
    out["coverage"] = out["answered"] / n_labels if n_labels else None
    out["classification"] = _class_score(
        class_parts, any(r.classification is not None for r in rows), range_edges_m
    )
    if not all_pred:
        return out | {"all_labels": None, "per_sequence": per_seq}
    pred, true = np.concatenate(all_pred), np.concatenate(all_true)
    ans, fr, gap = np.concatenate(answered), np.concatenate(frame_answered), np.concatenate(gaps)

    def metrics(mask: np.ndarray) -> dict | None:
        return localization_metrics(pred[mask], true[mask], range_edges_m) if mask.any() else None

    out["all_labels"] = metrics(np.ones(len(pred), bool))
    out["answered_labels"] = metrics(ans)
    if detail is not None:
        out["frame_answered_labels"] = metrics(fr)
        out["by_gap_s"] = [
            {"lo_s": lo, "hi_s": hi if np.isfinite(hi) else None, "count": int(m.sum())}
            | ({"rmse_mean_m": metrics(m)["rmse_mean_m"]} if m.any() else {})  # type: ignore[index]
            for lo, hi in zip(GAP_EDGES_S[:-1], GAP_EDGES_S[1:])
            for m in [(gap >= lo) & (gap < hi)]
        ]
    out["per_sequence"] = per_seq
    return out


def _class_score(parts: list[tuple[np.ndarray, ...]], answered: bool, range_edges_m) -> dict | None:
    """:func:`class_metrics` over every label of the sequences with classes (``parts``: per sequence the true
    ids, the answered ids, the true ranges, whether the sequence has an answer and its name; the classes: the
    truth's and the answers'), with ``blank`` (labels whose answer has no class), ``uncovered`` (labels of
    sequences without any answer) and ``sequences`` (:func:`per_sequence`: each sequence's most frequent answer
    against its class); None when the results answer no class or no label carries one."""
    if not answered or not parts:
        return None
    true, pred, range_m, covered, names = (np.concatenate(v) for v in zip(*parts))
    known = true >= 0
    if not known.any():
        return None
    ids = sorted(set(true[known].tolist()) | set(pred[pred >= 0].tolist()))
    return class_metrics(true, pred, ids, range_m, range_edges_m) | {
        "blank": int((known & covered & (pred < 0)).sum()),
        "uncovered": int((known & ~covered).sum()),
        "sequences": per_sequence(true[known], pred[known], names[known].astype(str), ids),
    }


def _detail_index(detail: Answers | None) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] | None:
    if detail is None:
        return None
    out = {}
    for name in dict.fromkeys(detail.sequence):
        idx = np.flatnonzero(np.asarray(detail.sequence, object) == name)
        idx = idx[np.argsort(detail.t[idx], kind="stable")]
        out[name] = (detail.t[idx], detail.source[idx], detail.gap_s[idx])
    return out


def _lookup(det, name: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Source and gap (s) of the side file's answers at times ``t`` (``""`` and NaN where it has none)."""
    src, gap = np.full(len(t), "", object), np.full(len(t), np.nan)
    if det is None or name not in det:
        return src, gap
    t_d, s_d, g_d = det[name]
    at = same_instant(t_d, t)
    src[at >= 0], gap[at >= 0] = s_d[at[at >= 0]], g_d[at[at >= 0]]
    return src, gap


def format_score(score: dict) -> str:
    """The human-readable lines of :func:`score_results`."""
    lines = [
        f"{score['answered']} of {score['labels']} labels answered ({100 * (score['coverage'] or 0):.1f} %)"
        + (
            f"; {score['uncovered_labels']} in sequences without any answer"
            if score["uncovered_labels"]
            else ""
        )
    ]
    for key, what in (
        ("all_labels", "every label (unanswered: nearest answer)"),
        ("answered_labels", "answered labels"),
        ("frame_answered_labels", "labels a frame answered"),
    ):
        m = score.get(key)
        if m:
            r = m["rmse_m"]
            lines.append(
                f"RMSE over {what} [{m['count']}]: x {r['x']:.4f} y {r['y']:.4f} z {r['z']:.4f} "
                f"mean {m['rmse_mean_m']:.4f} m"
            )
    if score.get("by_gap_s"):
        cells = [
            f"{b['lo_s']:g}-{'' if b['hi_s'] is None else format(b['hi_s'], 'g')} s: "
            + (f"{b['rmse_mean_m']:.3f} m [{b['count']}]" if b["count"] else "none")
            for b in score["by_gap_s"]
        ]
        lines.append("by gap to the nearest frame: " + ", ".join(cells))
    c = score.get("classification")
    if c:
        lines.append(
            f"class accuracy over every label [{c['count']}]: {100 * c['accuracy']:.1f} % "
            f"(blank answers {c['blank']}, labels without any answer {c['uncovered']}); "
            f"flights {c['sequences']['correct']}/{c['sequences']['count']}"
        )
        lines.append(format_confusion(c))
    return "\n".join(lines)


__all__ = ["GAP_EDGES_S", "Labels", "format_score", "labels_of_dataset", "labels_of_rows", "score_results"]
