"""A position at every instant asked about: per-frame estimates -> one track per sequence -> one answer per query.

The queries are the instants a user wants answered (a challenge template's rows, every labelled instant, or every
camera frame); the estimates are the frames the model answered, with their sigma (:mod:`prinet.train.uncertainty`).
The track (:mod:`prinet.track`) weighs each estimate by its sigma, gates outliers, and answers any query time:
``smooth`` looks ahead (forward filter + Rauch-Tung-Striebel, for ``prinet predict``), ``causal`` answers each
query from the frames up to it (the online filter of ``prinet edge``: one track per sequence, on the edge, which
holds the timestamps; a query before a sequence's first frame waits for that frame), ``none`` answers only the
frames themselves. Every answer says where it came from (:data:`SOURCES`); a sequence with no estimate at all
gets the run's prior (the training mean, with the ceiling's sigma), flagged ``none``.

For a run with a class head each answer also carries the drone's class: the sequence's decision from its frames
(:mod:`prinet.track.classes`, one decision per sequence as a flight carries one drone). By default
(``class_from="size"``) the drone's size decides wherever a frame with a LiDAR point measured it: the angle its box
spans times the depth of its estimate, the run's :class:`~prinet.train.size_class.SizeClassifier` on the mean log
size of those frames; the class head's probabilities decide a sequence without one (their mean, the frames with a
point outvoting those without), and every frame with ``class_from="head"``. Where the run has a crop
classifier (:mod:`prinet.train.crop_class`, run on the edge beside the encoder) its reading multiplies that
decision under ``class_from="size"``: the drone's shape and shade, where its size cannot tell.
``smooth`` decides from all of a sequence's frames (``offline``), ``causal`` from the frames up to the query
(:func:`~prinet.track.classes.online` over the sequence's frames, whose state lives where the position track's
does; a query before the first frame takes the first frame's), ``none`` gives each frame's own class. The frame's
own class and probability (:func:`~prinet.track.classes.per_frame`) are in the side file beside it
(:mod:`prinet.deploy.detail`).

Where the run answers so (:mod:`prinet.train.typed_box`), a frame whose depth view is empty enters the track with
its flight's box line (the decided class's: ``causal`` from the frames up to it, ``smooth`` and ``none`` from the
whole flight) in place of the network's image estimate, moved towards it by the run's trust. Under ``causal``
a frame without a point is a provisional estimate of the track (:class:`~prinet.track.OnlineTracker`): it answers
until the next frame with a point, which updates the state it never entered.

A frame without a point that the track does not take in (within ``LIDAR_REACH_S`` of a frame with one) still says
where the drone is seen: its box's centre gives the bearing to centimetres, where its size gives the range to
metres. Where the run's sigma table holds that split (``bearing``: ``SigmaTable.ray_cov``) the track's answer
at that frame's instant is fused with the frame's estimate under that covariance (a Kalman update of the answer
alone, gated as the track gates: the state never takes the frame in, so its flight-shared range error reaches no
other answer), and its sigma is the fused one.

Shapes: positions, sigma (N, 3) m; times (N,) s; probs (N, C) in the order of the run's class ids; log_size (N,)
log m, NaN where unknown
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from prinet.data.results import ResultRow
from prinet.track import OnlineTracker, TrackConfig, smooth
from prinet.track.classes import Appearance, Posterior, as_appearance, offline, online, per_frame

SOURCES = ("frame", "track", "extrapolated", "none")
#: ``box_answer(rows, positions, class_ids, seen, cumulative)``: the answers (E, 3) of the E frames among one
#: flight's ``rows`` (M,, in time order) whose depth views are empty (``~seen``), from the network's ``positions``
#: (M, 3), the decided ``class_ids`` (M,) and the flight's shift measured on its frames with a point (``cumulative``:
#: on those up to each frame; :meth:`prinet.train.typed_box.TypedBox.flight_line`), and how many times the run's
#: sigma along the ray each is off (E,) (:meth:`prinet.train.typed_box.TypedBox.radial_scale`).
BoxAnswer = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool], tuple[np.ndarray, np.ndarray]]
#: ``bearing(positions, radial_scale)``: the covariances (M, 3, 3) of estimates ``positions`` (M, 3) without a
#: LiDAR point, their sigma along the ray times ``radial_scale`` (M,).
Bearing = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: How far (s) from every frame with a LiDAR point a frame without one must be to enter the track: its image-only
#: error is biased per flight, so near LiDAR frames the track does better bridging them. One value for both
#: modes, chosen on the validation flights of a held-out scenario (bench/instants.py --split val; docs/accuracy.md,
#: "Every instant"): reach 0 / 0.5 / 1 / 2 / 5 s -> offline 0.810 / 0.741 / 0.733 / 0.745 / 0.745 m, online
#: 1.029 / 0.972 / 0.938 / 0.828 / 0.758 m (mean per-axis RMSE over every label): the best online, 1.6 % from the
#: best offline.
LIDAR_REACH_S = 5.0
MODES = ("smooth", "causal", "none")
#: Two timestamps closer than this are one instant (results CSVs write ``repr`` floats; labels parse from names).
SAME_INSTANT_S = 1e-4


@dataclass
class Answers:
    """One answer per query: the position and its sigma, where it came from, and the frame's own estimate at that
    instant (NaN where no frame answered it; ``empty``: its depth view held no point; ``gated``: the track
    rejected it as an outlier); the class id decided for its sequence and its probability, and the frame's own
    (-1 and NaN where there is none: a run without a class head, no frame)."""

    sequence: list[str]
    t: np.ndarray
    position: np.ndarray
    sigma: np.ndarray
    source: np.ndarray
    track: np.ndarray
    gap_s: np.ndarray
    frame_position: np.ndarray
    frame_sigma: np.ndarray
    empty: np.ndarray
    gated: np.ndarray
    class_id: np.ndarray
    class_prob: np.ndarray
    frame_class: np.ndarray
    frame_class_prob: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def rows(self) -> list[ResultRow]:
        return [
            ResultRow(s, float(t), tuple(float(v) for v in p), None if c < 0 else int(c))
            for s, t, p, c in zip(self.sequence, self.t, self.position, self.class_id)
        ]

    def counts(self) -> dict[str, int]:
        found = Counter(self.source.tolist())
        return {s: int(found.get(s, 0)) for s in SOURCES}


def answer_instants(
    frames: list,
    positions: np.ndarray,
    sigma: np.ndarray,
    queries: dict[str, np.ndarray] | None,
    mode: str = "smooth",
    config: TrackConfig | None = None,
    prior: tuple[np.ndarray, np.ndarray] | None = None,
    lidar_reach_s: float | None = None,
    probs: np.ndarray | None = None,
    classes: tuple[int, ...] = (),
    log_size: np.ndarray | None = None,
    posterior: Posterior | None = None,
    appearance: Appearance | np.ndarray | None = None,
    box_answer: BoxAnswer | None = None,
    bearing: Bearing | None = None,
) -> Answers:
    """Answers at ``queries`` (sequence name -> times; ``None``: the frames' own times) from the per-frame
    estimates ``positions`` / ``sigma`` (N, 3) of ``frames`` (``EdgeFrame``: ``sequence``, ``t``, ``empty``).

    ``mode`` is one of :data:`MODES`; with ``none`` only the instants a frame answered get an answer (the rest of
    ``queries`` is dropped). ``prior``: (position (3,), sigma (3,)) for a sequence without any estimate.
    ``lidar_reach_s`` (default :data:`LIDAR_REACH_S`): see :func:`in_track`. ``probs``: the frames' class
    probabilities (N, C) for the class ids ``classes`` (C of them), ``None`` for a run without a class head;
    ``log_size`` (N,) and ``posterior`` (over the same ``classes``): the frames' sizes and the size classifier
    that decides from them (see the module docstring; ``None``: the probabilities decide); ``appearance``: the
    crop classifier's reading of the frames (an :class:`~prinet.track.classes.Appearance`, or its probabilities
    (N, C) alone), which multiplies the decision (``None``: none). ``box_answer``: where
    given (with ``probs``), a frame whose depth view is empty is answered by ``box_answer`` (:data:`BoxAnswer`:
    its flight's box line, :mod:`prinet.train.typed_box`) before it enters the track, the class
    its sequence decided for it (``causal``: from the frames up to it; ``smooth`` and ``none``: from all of them,
    so that ``none`` answers each frame as :func:`prinet.train.evaluate.evaluate_run` scores it). ``bearing``: the
    covariance of a frame without a point (see the module docstring; ``None``: such a frame outside the track
    answers nothing).
    """
    if mode not in MODES:
        raise ValueError(f"--track: expected one of {list(MODES)}, found {mode!r}")
    if probs is not None:
        probs = np.asarray(probs, np.float64)
    if (probs is None) != (not classes) or (probs is not None and probs.shape != (len(frames), len(classes))):
        found = None if probs is None else probs.shape
        raise ValueError(
            f"class probabilities: expected ({len(frames)}, {len(classes)}) for classes {list(classes)}, "
            f"found {found}"
        )
    if log_size is not None:
        log_size = np.asarray(log_size, np.float64)
        if probs is None or posterior is None or log_size.shape != (len(frames),):
            raise ValueError(
                f"sizes: expected log_size ({len(frames)},) with the class probabilities and a posterior, "
                f"found {log_size.shape}"
            )
    if appearance is not None:
        if probs is None:
            raise ValueError("crop class probabilities: given without the class probabilities")
        try:
            appearance = as_appearance(appearance, probs.shape)
        except ValueError as exc:
            raise ValueError(f"crop class probabilities: {exc}") from None
    lidar_reach_s = LIDAR_REACH_S if lidar_reach_s is None else lidar_reach_s
    config = config or TrackConfig()
    positions = np.asarray(positions, np.float64).reshape(-1, 3)
    sigma = np.asarray(sigma, np.float64).reshape(-1, 3)
    by_seq = frames_by_sequence(frames)
    if queries is None or mode == "none":
        queries = {s: np.asarray([frames[i].t for i in idx], np.float64) for s, idx in by_seq.items()}
    parts = []
    for name, query_t in queries.items():
        idx = np.asarray(by_seq.get(name, []), np.int64)
        t_f = np.asarray([frames[i].t for i in idx], np.float64)
        empty_f = np.asarray([frames[i].empty for i in idx], bool)
        parts.append(
            _answer_sequence(
                name,
                t_f,
                positions[idx],
                sigma[idx],
                empty_f,
                np.asarray(query_t, np.float64),
                mode,
                config,
                prior,
                lidar_reach_s,
                None
                if probs is None
                else (probs[idx], tuple(classes), None if appearance is None else appearance[idx]),
                None if log_size is None else (log_size[idx], posterior),
                None if box_answer is None else partial(_rows_of, box_answer, idx),
                bearing,
            )
        )
    return _concat(parts)


def frames_by_sequence(frames) -> dict[str, list[int]]:
    """The indices of ``frames`` (``EdgeFrame``) per sequence name, in frame order: the order in which
    :func:`answer_instants` answers the frames' own times (``queries=None``)."""
    by_seq: dict[str, list[int]] = {}
    for i, f in enumerate(frames):
        by_seq.setdefault(f.sequence, []).append(i)
    return by_seq


def order_as_template(answers: Answers, rows: list[tuple[str, float, str]]) -> Answers:
    """``answers`` in the order of template ``rows`` (folder name, time, name as written), under the written names."""
    index = {(s, float(t)): i for i, (s, t) in enumerate(zip(answers.sequence, answers.t))}
    try:
        order = np.asarray([index[(name, float(t))] for name, t, _ in rows], np.int64)
    except KeyError as exc:
        raise ValueError(
            f"template row {exc.args[0]} has no answer (a bug: every query is answered)"
        ) from None
    fields = {k: getattr(answers, k)[order] for k in _ARRAYS}
    return Answers([written for _, _, written in rows], **fields)


_ARRAYS = (
    "t",
    "position",
    "sigma",
    "source",
    "track",
    "gap_s",
    "frame_position",
    "frame_sigma",
    "empty",
    "gated",
    "class_id",
    "class_prob",
    "frame_class",
    "frame_class_prob",
)


def nearest(t_sorted: np.ndarray, t: np.ndarray) -> np.ndarray:
    """For each time of ``t`` (N,) the index of the nearest element of the non-empty ``t_sorted`` (M,).
    Shapes: -> (N,) int64."""
    m = len(t_sorted)
    j = np.searchsorted(t_sorted, t)
    lo, hi = np.clip(j - 1, 0, m - 1), np.clip(j, 0, m - 1)
    return np.where(np.abs(t - t_sorted[lo]) <= np.abs(t_sorted[hi] - t), lo, hi).astype(np.int64)


def same_instant(t_sorted: np.ndarray, t: np.ndarray) -> np.ndarray:
    """For each time of ``t`` (N,) the index of the element of ``t_sorted`` (M,) at the same instant (within
    :data:`SAME_INSTANT_S`), -1 for none. Shapes: -> (N,) int64."""
    if not len(t_sorted):
        return np.full(len(t), -1, np.int64)
    idx = nearest(t_sorted, t)
    return np.where(np.abs(t_sorted[idx] - t) <= SAME_INSTANT_S, idx, -1)


def in_track(t: np.ndarray, empty: np.ndarray, reach_s: float, causal: bool = False) -> np.ndarray:
    """Which estimates (times ``t`` (M,) sorted, ``empty`` (M,)) the track takes: every frame with a LiDAR point,
    and a frame without one only farther than ``reach_s`` from any frame with one (``causal``: from the latest
    earlier one). Shapes: -> (M,) bool."""
    t_pts = t[~empty]
    if not len(t_pts):
        return np.ones(len(t), bool)
    j = np.searchsorted(t_pts, t, side="right")
    before = np.where(j > 0, t - t_pts[np.maximum(j - 1, 0)], np.inf)
    after = np.where(j < len(t_pts), t_pts[np.minimum(j, len(t_pts) - 1)] - t, np.inf)
    dist = before if causal else np.minimum(before, after)
    return ~empty | (dist > reach_s)


def _answer_sequence(
    name,
    t_f,
    pos_f,
    sig_f,
    empty_f,
    query_t,
    mode,
    config,
    prior,
    reach_s,
    class_probs,
    sizes,
    box_answer=None,
    bearing=None,
) -> Answers:
    n = len(query_t)
    order = np.argsort(t_f, kind="stable")
    t_f, pos_f, sig_f, empty_f = t_f[order], pos_f[order], sig_f[order], empty_f[order]
    scale_f = np.ones(len(t_f))  # each frame's sigma along its ray over the run's (a box line's: its own)
    size = () if sizes is None else (sizes[0][order], sizes[1])
    crop = None if class_probs is None or class_probs[2] is None else class_probs[2][order]
    if box_answer is not None and class_probs is not None and empty_f.any():
        decided = _frame_classes(mode, empty_f, class_probs[0][order], *size, crop)
        ids = np.asarray(class_probs[1], np.int64)[decided]
        pos_f = pos_f.copy()
        pos_f[empty_f], scale_f[empty_f] = box_answer(order, pos_f, ids, ~empty_f, mode == "causal")
    at = same_instant(t_f, query_t)  # the frame answering each query
    has = at >= 0
    frame_pos = np.full((n, 3), np.nan)
    frame_sig = np.full((n, 3), np.nan)
    frame_pos[has], frame_sig[has] = pos_f[at[has]], sig_f[at[has]]
    empty = np.zeros(n, bool)
    empty[has] = empty_f[at[has]]
    gated = np.zeros(n, bool)
    if mode == "none" or not len(t_f):
        if not len(t_f):  # nothing estimated in this flight: the prior (below), flagged
            pos, sig, source = np.full((n, 3), np.nan), np.full((n, 3), np.nan), np.full(n, "none", object)
        else:
            pos, sig, source = frame_pos, frame_sig, np.full(n, "frame", object)
        track, gap = np.zeros(n, np.int64), _gaps(t_f, query_t)
    else:
        use = in_track(t_f, empty_f, reach_s, causal=mode == "causal")
        rejected = np.zeros(len(t_f), bool)
        if mode == "smooth":
            ans = smooth(t_f[use], pos_f[use], sig_f[use], query_t, config)
            pos, sig, source, track, gap = ans.position, ans.sigma, ans.source, ans.track_id, ans.gap_s
            rejected[use] = ans.rejected
        else:
            pos, sig, source, track, gap, rejected[use] = _causal(
                t_f[use], pos_f[use], sig_f[use], empty_f[use], query_t, config
            )
        gated[has] = rejected[at[has]]
        if bearing is not None:  # the frames without a point the track left out: their bearing
            rows = np.flatnonzero(has & empty & np.isfinite(pos).all(axis=1))
            rows = rows[~use[at[rows]]]
            cov = bearing(frame_pos[rows], scale_f[at[rows]])
            pos[rows], sig[rows], turned_away = _with_bearing(
                pos[rows], sig[rows], frame_pos[rows], cov, config.gate_chi2
            )
            gated[rows] |= turned_away
    pos, sig, source = np.array(pos, np.float64), np.array(sig, np.float64), np.asarray(source, object)
    unanswered = ~np.isfinite(pos).all(axis=1)  # a flight without any estimate: the prior
    if unanswered.any() and prior is not None:
        pos[unanswered], sig[unanswered], source[unanswered] = prior[0], prior[1], "none"
    if class_probs is None:
        no_class = (np.full(n, -1, np.int64), np.full(n, np.nan))
        classes = no_class + no_class
    else:
        classes = _answer_classes(
            mode, t_f, empty_f, class_probs[0][order], class_probs[1], query_t, at, *size, appearance_f=crop
        )
    return Answers(
        [name] * n,
        query_t,
        np.asarray(pos, np.float64),
        np.asarray(sig, np.float64),
        np.asarray(source, object),
        np.asarray(track, np.int64),
        np.asarray(gap, np.float64),
        frame_pos,
        frame_sig,
        empty,
        gated,
        *classes,
    )


def _answer_classes(
    mode, t_f, empty_f, probs_f, classes, query_t, at, log_size_f=None, posterior=None, appearance_f=None
) -> tuple[np.ndarray, ...]:
    """The class answers of one sequence's queries ``query_t`` (Q,) from its frames' probabilities ``probs_f``
    (M, C), sizes ``log_size_f`` (M,) and crop classifier's reading ``appearance_f`` (of M frames) at the sorted
    times ``t_f`` (``empty_f``: no LiDAR point, outvoted by the frames with one, its size not measured; ``at``: the
    frame at each query's instant, -1 for none): the decided class id and probability (see the module docstring)
    and the frame's own. Shapes: -> 4 x (Q,)."""
    n = len(query_t)
    decided, decided_p = np.full(n, -1, np.int64), np.full(n, np.nan)
    own, own_p = np.full(n, -1, np.int64), np.full(n, np.nan)
    has = at >= 0
    cues, one = (log_size_f, posterior, appearance_f), np.zeros(len(t_f), np.int64)  # one sequence: one group
    frame_index, frame_prob = per_frame(probs_f, ~empty_f, *cues)
    own[has], own_p[has] = frame_index[at[has]], frame_prob[at[has]]
    if mode == "none":
        decided, decided_p = own, own_p.copy()
    elif mode == "smooth" and len(t_f):
        index, prob = offline(probs_f, one, ~empty_f, *cues)
        decided[:], decided_p[:] = index[0], prob[0]
    elif mode == "causal" and len(t_f):
        index, prob = online(probs_f, one, ~empty_f, *cues)
        # the frames up to each query; a query before the first frame waits for it, as its position does
        seen = np.maximum(np.searchsorted(t_f, query_t + SAME_INSTANT_S, side="right"), 1)
        decided[:], decided_p[:] = index[seen - 1], prob[seen - 1]
    ids = np.asarray((*classes, -1), np.int64)  # head index -> class id, and -1 (none) -> -1
    return ids[decided], decided_p, ids[own], own_p


def _frame_classes(mode, empty_f, probs_f, log_size_f=None, posterior=None, appearance_f=None) -> np.ndarray:
    """Each frame's class index as its flight decides it for its box line under ``mode``: ``causal`` from the
    frames up to it, else (``smooth``, ``none``) from all of them (one sequence, frames in time order; see
    :func:`_answer_classes`). Shapes: -> (M,)"""
    decide = online if mode == "causal" else offline
    return decide(probs_f, np.zeros(len(probs_f), np.int64), ~empty_f, log_size_f, posterior, appearance_f)[0]


def _with_bearing(pos, sig, frame_pos, frame_cov, gate_chi2: float):
    """Answers ``pos`` (M, 3) of per-axis sigma ``sig`` updated by the frames' estimates ``frame_pos`` (M, 3) of
    covariance ``frame_cov`` (M, 3, 3), one Kalman step each; a frame whose squared Mahalanobis innovation exceeds
    ``gate_chi2`` leaves its answer as it was. Shapes: -> pos (M, 3), sigma (M, 3), turned away (M,) bool."""
    P = sig[:, :, None] ** 2 * np.eye(3)  # (M, 3, 3) the answer's covariance, diagonal
    S = P + frame_cov
    y = frame_pos - pos
    d2 = (y * np.linalg.solve(S, y[..., None])[..., 0]).sum(axis=1)
    K = np.linalg.solve(S, P).swapaxes(-1, -2)  # P S^-1 (P and S symmetric)
    ok = d2 <= gate_chi2
    new_pos = np.where(ok[:, None], pos + (K @ y[..., None])[..., 0], pos)
    new_var = np.diagonal(P - K @ P, axis1=1, axis2=2)
    return new_pos, np.where(ok[:, None], np.sqrt(new_var), sig), ~ok


def _rows_of(box_answer: BoxAnswer, idx: np.ndarray, rows: np.ndarray, *args) -> np.ndarray:
    """``box_answer`` of a sequence's frames ``rows`` (positions within the sequence) as rows of every frame."""
    return box_answer(idx[rows], *args)


def _gaps(t_f: np.ndarray, query_t: np.ndarray) -> np.ndarray:
    if not len(t_f):
        return np.full(len(query_t), np.inf)
    return np.abs(query_t - t_f[nearest(t_f, query_t)])


def _causal(t_f, pos_f, sig_f, empty_f, query_t, config):
    """The online filter as a live edge runs it: each query answered from the frames up to its time, and a query
    before the sequence's first frame (which no frame up to it answers) at that frame, as soon as it arrives: its
    estimate, ``extrapolated`` back with the sigma the filter gives the same gap forward. A live edge answers
    those instants late by that gap; every other answer is on time. The frames without a point (``empty_f``) are
    the tracker's provisional estimates (:class:`OnlineTracker`): they answer until the next frame with one,
    which updates the state they never entered."""
    n = len(query_t)
    pos, sig = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    source = np.full(n, "none", object)
    track, gap = np.zeros(n, np.int64), np.full(n, np.inf)
    rejected = np.zeros(len(t_f), bool)
    tracker = OnlineTracker(config)
    q_order = np.argsort(query_t, kind="stable")
    # the queries before the first frame (t_f holds at least one: a sequence without frames never gets here)
    early = q_order[: np.searchsorted(query_t[q_order], t_f[0] - SAME_INSTANT_S, side="left")]
    rejected[0] = bool(tracker.update(t_f[0], pos_f[0], sig_f[0], empty_f[0]).rejected[0])
    if len(early):
        lag = t_f[0] - query_t[early]  # (E,) s
        at, grown = tracker.answer(t_f[0]), tracker.answer(t_f[0] + lag)
        pos[early], sig[early], source[early] = at.position[0], grown.sigma, "extrapolated"
        track[early], gap[early] = at.track_id[0], lag
    j = 1
    for q in q_order[len(early) :]:
        while j < len(t_f) and t_f[j] <= query_t[q] + SAME_INSTANT_S:
            rejected[j] = bool(tracker.update(t_f[j], pos_f[j], sig_f[j], empty_f[j]).rejected[0])
            j += 1
        a = tracker.answer(max(query_t[q], t_f[j - 1]))  # a frame up to SAME_INSTANT_S late is this instant's
        pos[q], sig[q], source[q] = a.position[0], a.sigma[0], a.source[0]
        track[q], gap[q] = a.track_id[0], a.gap_s[0]
    return pos, sig, source, track, gap, rejected


def _concat(parts: list[Answers]) -> Answers:
    if not parts:
        e3, ids = np.zeros((0, 3)), np.zeros(0, np.int64)
        return Answers([], np.zeros(0), e3, e3, np.zeros(0, object), ids, np.zeros(0), e3, e3,
                       np.zeros(0, bool), np.zeros(0, bool), ids, np.zeros(0), ids, np.zeros(0))  # fmt: skip
    cat = {k: np.concatenate([getattr(p, k) for p in parts]) for k in _ARRAYS}
    return Answers([s for p in parts for s in p.sequence], **cat)


__all__ = [
    "nearest",
    "order_as_template",
    "frames_by_sequence",
    "MODES",
    "SOURCES",
    "Answers",
    "answer_instants",
]
