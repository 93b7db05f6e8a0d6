"""The causal half of the tracker: a gated Kalman filter over per-frame estimates, offline and online.

Each estimate is predicted to from the latest accepted state and gated on the squared Mahalanobis distance
of its innovation, ``y^T S^-1 y`` with ``S = H P H^T + R``: the state's own uncertainty is in ``S``, so
after a run of image-only (sigma ~2.5 m) estimates the gate is wide enough for the first LiDAR
(sigma ~0.1 m) estimate. Accepted estimates update the state; rejected ones change nothing. Estimates at one
time are applied one after another (each gated): for accepted ones this equals fusing them by inverse
variance. A gap over ``max_gap_s`` since the latest accepted estimate starts a new track; so do
``reinit_after`` consecutive rejections that agree with each other (see :class:`TrackConfig`).

:func:`forward_pass` records every state for the smoother; :class:`OnlineTracker` keeps only the latest;
both drive the same :class:`_Engine`, so :func:`filter_forward` answers what an ``OnlineTracker`` fed the
same estimates answers at the same times.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from prinet.track.answer import (
    EXTRAPOLATED,
    FRAME,
    FRAME_TOL_S,
    TrackAnswer,
    check_estimates,
    check_times,
    empty_answer,
    source_array,
)
from prinet.track.model import TrackConfig, initial_state, process_noise, step_matrices, transition

# A track started by re-initialisation takes its velocity from the buffered estimates: its prior velocity
# sigma is this many times init_velocity_sigma (a fresh track with the narrow prior could turn away every
# estimate of a drone faster than the prior allows, and never start). Acceleration keeps its prior, so
# three estimates still test each other under "ca".
REINIT_VELOCITY_SCALE = 10.0


@dataclass
class ForwardPass:
    """Every step of a forward pass over time-sorted estimates (``forward_pass``).

    ``xp, Pp``: the prediction from the track's previous accepted estimate (at a track's first estimate:
    its initial state); ``xf, Pf``: the state after the estimate (NaN where rejected). ``accepted`` and
    ``track`` are final (a discarded track's estimates end up rejected, track -1). ``causal_*``: the state
    the online tracker held right after each step (latest accepted state, its time and track), recorded
    when ``causal=True``.

    Shapes: t (M,) s sorted; accepted (M,) bool; track (M,) int64; xp, xf (M, 3, d); Pp, Pf (M, 3, d, d);
    causal_x (M, 3, d), causal_P (M, 3, d, d), causal_t (M,), causal_track (M,).
    """

    t: np.ndarray
    accepted: np.ndarray
    track: np.ndarray
    xp: np.ndarray
    Pp: np.ndarray
    xf: np.ndarray
    Pf: np.ndarray
    causal_x: np.ndarray | None = None
    causal_P: np.ndarray | None = None
    causal_t: np.ndarray | None = None
    causal_track: np.ndarray | None = None


class _Engine:
    """Gating, track starts and re-initialisation, one estimate at a time; records into a ForwardPass."""

    def __init__(self, config: TrackConfig, record: ForwardPass | None = None):
        self.config = config
        self.d = config.state_dim
        self.q = config.noise_density
        self.record = record
        self.x: np.ndarray | None = None  # (3, d) latest accepted state
        self.P: np.ndarray | None = None  # (3, d, d)
        self.t_acc = -np.inf
        self.track = -1
        self.n_tracks = 0
        self.n_accepted = 0  # in the current track
        self.track_steps: list[int] = []  # recorded steps accepted into the current track
        self.buffer: list[tuple[int, float, np.ndarray, np.ndarray]] = []  # consecutive rejections

    def _predict(self, x, P, t_from: float, t: float) -> tuple[np.ndarray, np.ndarray]:
        F, Q = step_matrices(t - t_from, self.d, self.q)  # (d, d) each
        return x @ F.T, F @ P @ F.T + Q

    @staticmethod
    def _innovation(xp, Pp, z, r) -> tuple[np.ndarray, np.ndarray, float]:
        s = Pp[:, 0, 0] + r  # (3,) H P H^T + R, diagonal since the axes are independent
        y = z - xp[:, 0]
        return y, s, float((y * y / s).sum())

    @staticmethod
    def _update(xp, Pp, y, s) -> tuple[np.ndarray, np.ndarray]:
        K = Pp[:, :, 0] / s[:, None]  # (3, d) gain
        return xp + K * y[:, None], Pp - K[:, :, None] * Pp[:, None, 0, :]  # P - K S K^T, S K^T = P[0, :]

    def _store(self, k: int, xp, Pp, x, P) -> None:
        rec = self.record
        if rec is not None:  # (online, nothing is kept: a session may run for hours)
            rec.accepted[k], rec.track[k] = True, self.track
            rec.xp[k], rec.Pp[k], rec.xf[k], rec.Pf[k] = xp, Pp, x, P
            self.track_steps.append(k)

    def _start(self, k: int, t: float, z: np.ndarray, r: np.ndarray) -> None:
        self.track, self.n_tracks = self.n_tracks, self.n_tracks + 1
        self.x, self.P = initial_state(z, r, self.config)
        self.t_acc, self.n_accepted, self.track_steps, self.buffer = t, 1, [], []
        self._store(k, self.x, self.P, self.x, self.P)

    def process(self, k: int, t: float, z: np.ndarray, r: np.ndarray) -> bool:
        """Feed estimate ``k`` (time ``t``, position ``z`` (3,), variances ``r`` (3,)); True if accepted."""
        if self.track < 0 or t - self.t_acc > self.config.max_gap_s:
            self._start(k, t, z, r)
            return True
        xp, Pp = self._predict(self.x, self.P, self.t_acc, t)
        y, s, d2 = self._innovation(xp, Pp, z, r)
        if d2 <= self.config.gate_chi2:
            self.x, self.P = self._update(xp, Pp, y, s)
            self.t_acc, self.buffer = t, []
            self.n_accepted += 1
            self._store(k, xp, Pp, self.x, self.P)
            return True
        self.buffer.append((k, t, z, r))
        return len(self.buffer) >= self.config.reinit_after and self._reinit()

    def _replay(self, x, P, t_acc: float, inflate: bool = False):
        """The buffered rejections through a state (None: a fresh track at the oldest), the oldest forced
        in (with ``inflate``: after widening the position variance until each axis's innovation is 1 sigma);
        None if any later one is gated out, else (steps, x, P, t_acc)."""
        steps = []
        for i, (k, t, z, r) in enumerate(self.buffer):
            if x is None:  # velocity from the first two, so a fast drone is not turned away by the prior
                x, P = initial_state(z, r, self.config, velocity_scale=REINIT_VELOCITY_SCALE)
                steps.append((k, x, P, x, P))
                t_acc = t
                continue
            xp, Pp = self._predict(x, P, t_acc, t)
            y, s, d2 = self._innovation(xp, Pp, z, r)
            if i == 0 and inflate:
                extra = np.maximum(y * y - s, 0.0)
                Pp = Pp.copy()
                Pp[:, 0, 0] += extra
                s = s + extra
            elif i > 0 and d2 > self.config.gate_chi2:
                return None
            x, P = self._update(xp, Pp, y, s)
            steps.append((k, xp, Pp, x, P))
            t_acc = t
        return steps, x, P, t_acc

    def _reinit(self) -> bool:
        """Take the buffered rejections if they agree with each other, else drop the oldest from the buffer
        (it stays rejected). Into the current track when it has support and accepts the rest once the
        oldest is forced in (plainly, so the smoother pulls the biased side fully; failing that with the
        position variance widened, so the velocity survives the jump), else as a new track."""
        long_track = self.n_accepted >= self.config.reinit_after
        merged = None
        if long_track and self.config.reinit_merge:
            merged = self._replay(self.x, self.P, self.t_acc)
            if merged is None:
                merged = self._replay(self.x, self.P, self.t_acc, inflate=True)
        trial = merged if merged is not None else self._replay(None, None, self.t_acc)
        if trial is None:
            self.buffer.pop(0)
            return False
        steps, x, P, t_acc = trial
        if merged is not None:
            self.n_accepted += len(steps)
        else:
            if not long_track:  # a short track that lost to a better supported one
                if self.record is not None:
                    self.record.accepted[self.track_steps] = False
                    self.record.track[self.track_steps] = -1
            else:
                self.track, self.n_tracks = self.n_tracks, self.n_tracks + 1
            self.n_accepted, self.track_steps = len(steps), []
        self.x, self.P, self.t_acc, self.buffer = x, P, t_acc, []
        for step in steps:
            self._store(*step)
        return True


def forward_pass(
    t: np.ndarray, pos: np.ndarray, sigma: np.ndarray, config: TrackConfig, causal: bool = False
) -> ForwardPass:
    """Run the gated filter over validated, time-sorted estimates and record every step.

    Shapes: t (M,) s non-decreasing, pos (M, 3) m, sigma (M, 3) m -> ForwardPass.
    """
    m, d = t.shape[0], config.state_dim
    if m > 1 and (np.diff(t) < 0).any():
        raise ValueError("forward_pass: t: expected non-decreasing times (smooth() sorts them)")
    rec = ForwardPass(
        t=t,
        accepted=np.zeros(m, bool),
        track=np.full(m, -1, np.int64),
        xp=np.full((m, 3, d), np.nan),
        Pp=np.full((m, 3, d, d), np.nan),
        xf=np.full((m, 3, d), np.nan),
        Pf=np.full((m, 3, d, d), np.nan),
    )
    if causal:
        rec.causal_x, rec.causal_P = np.empty((m, 3, d)), np.empty((m, 3, d, d))
        rec.causal_t, rec.causal_track = np.empty(m), np.empty(m, np.int64)
    engine = _Engine(config, rec)
    var = sigma**2
    for k in range(m):
        engine.process(k, float(t[k]), pos[k], var[k])
        if causal:
            rec.causal_x[k], rec.causal_P[k] = engine.x, engine.P
            rec.causal_t[k], rec.causal_track[k] = engine.t_acc, engine.track
    return rec


def extrapolate(x: np.ndarray, P: np.ndarray, tau: np.ndarray, config: TrackConfig):
    """Predict states ``tau`` seconds ahead (negative: back), capped at ``max_extrapolation_s``.

    Beyond the cap the position stays where the capped prediction put it and its variance grows by
    ``(v^2 + var(v)) * excess^2`` per axis: a constant-velocity guess far from the data is worse than
    holding still, and the sigma says how far the drone may have moved.

    Shapes: x (N, 3, d), P (N, 3, d, d), tau (N,) s -> position (N, 3) m, variance (N, 3) m^2.
    """
    d, cap = config.state_dim, config.max_extrapolation_s
    tau_c = np.clip(tau, -cap, cap)
    F = transition(tau_c, d)[:, None]  # (N, 1, d, d)
    Q = process_noise(tau_c, d, config.noise_density)[:, None]
    xq = (F @ x[..., None])[..., 0]  # (N, 3, d)
    Pq = F @ P @ F.swapaxes(-1, -2) + Q  # (N, 3, d, d)
    excess = (np.abs(tau) - np.abs(tau_c))[:, None]  # (N, 1)
    return xq[..., 0], Pq[..., 0, 0] + (xq[..., 1] ** 2 + Pq[..., 1, 1]) * excess**2


def _causal_answer(x, P, t_acc, track, query_t, config: TrackConfig, answer: TrackAnswer, rows) -> None:
    """Answers ``rows`` of ``answer`` from the latest accepted states (x (n, 3, d), t_acc (n,), ...)."""
    tau = query_t - t_acc
    pos, var = extrapolate(x, P, tau, config)
    answer.position[rows], answer.sigma[rows] = pos, np.sqrt(var)
    answer.source[rows] = np.where(np.abs(tau) <= FRAME_TOL_S, FRAME, EXTRAPOLATED)
    answer.track_id[rows], answer.gap_s[rows] = track, np.abs(tau)


def filter_forward(t, pos, sigma, query_t, config: TrackConfig | None = None) -> TrackAnswer:
    """Causal (filtered, not smoothed) answers at ``query_t``: each from the estimates at or before it.

    Equal to an :class:`OnlineTracker` fed the estimates in time order and asked at each query time. A
    query before any estimate is "none"; every other one is "frame" (at the latest accepted estimate) or
    "extrapolated" (after it). ``rejected`` holds the final decisions (a discarded track's estimates too).

    Shapes: t (M,) s any order, pos (M, 3) m, sigma (M, 3) m, query_t (N,) s -> TrackAnswer.
    """
    config = TrackConfig() if config is None else config
    t, pos, sigma = check_estimates("filter_forward", t, pos, sigma)
    query_t = check_times("filter_forward", "query_t", query_t)
    answer = empty_answer(query_t.shape[0], t.shape[0])
    if t.shape[0] == 0:
        return answer
    order = np.argsort(t, kind="stable")
    rec = forward_pass(t[order], pos[order], sigma[order], config, causal=True)
    answer.rejected[order], answer.estimate_track_id[order] = ~rec.accepted, rec.track
    k = np.searchsorted(rec.t, query_t, side="right") - 1  # latest estimate at or before each query
    rows = np.flatnonzero(k >= 0)
    k = k[rows]
    _causal_answer(
        rec.causal_x[k],
        rec.causal_P[k],
        rec.causal_t[k],
        rec.causal_track[k],
        query_t[rows],
        config,
        answer,
        rows,
    )
    return answer


class OnlineTracker:
    """Causal tracker for one (client, sequence): feed estimates in time order, ask at any later time.

    ``update`` returns the filtered answer at the estimate's time with ``rejected`` (1,) saying whether the
    gate turned it away (decided then: a later re-initialisation does not revise it).

    A ``provisional`` estimate (an image-only frame, whose error a flight's frames share) goes into a copy of the
    state, which answers until the next plain estimate; that one updates the state the provisional ones never
    entered (coasted over them, or a new track where it has none). Fed as plain estimates, a flight's first
    image-only frames start the track and the first LiDAR frame after them, metres away and 0.1-0.2 s later,
    reads as a velocity of metres per second that the track then carries (``bench/instants.py``,
    docs/accuracy.md, "Every instant").
    """

    def __init__(self, config: TrackConfig | None = None):
        self.config = TrackConfig() if config is None else config
        self._engine = _Engine(self.config)
        self._side: _Engine | None = None  # the state with the provisional estimates since the last plain one
        self._t_last = -np.inf
        self._count = 0

    def update(self, t: float, pos, sigma, provisional: bool = False) -> TrackAnswer:
        """Feed one estimate (``provisional``: see the class docstring). Shapes: t scalar s, pos (3,) m, sigma
        (3,) m -> TrackAnswer (N = M = 1)."""
        where = "OnlineTracker.update"
        if np.ndim(t) != 0:
            raise ValueError(f"{where}: t: expected a scalar, found shape {np.shape(t)}")
        t, p, s = float(t), np.asarray(pos, np.float64), np.asarray(sigma, np.float64)
        for name, value in (("pos", p), ("sigma", s)):
            if value.shape != (3,):
                raise ValueError(f"{where}: {name}: expected shape (3,), found {value.shape}")
        if not (np.isfinite(t) and np.isfinite(p).all() and np.isfinite(s).all() and (s > 0).all()):
            check_estimates(where, [t], p[None], s[None])  # raises the message naming what is wrong
        if t < self._t_last:
            raise ValueError(f"{where}: t: expected >= the previous estimate's {self._t_last}, found {t}")
        self._t_last = t
        if provisional and self._side is None:
            self._side = copy.deepcopy(self._engine)
        elif not provisional and self._side is not None:  # track ids stay unique across both states
            self._engine.n_tracks = max(self._engine.n_tracks, self._side.n_tracks)
            self._side = None
        eng = self._answering
        accepted = eng.process(self._count, t, p, s * s)
        self._count += 1
        if accepted:  # the answer at an accepted estimate is the updated state itself
            answer = TrackAnswer(
                position=eng.x[None, :, 0].copy(),
                sigma=np.sqrt(eng.P[None, :, 0, 0]),
                source=np.array([FRAME], source_array(0).dtype),
                track_id=np.array([eng.track], np.int64),
                gap_s=np.zeros(1),
                rejected=np.zeros(1, bool),
                estimate_track_id=np.array([eng.track], np.int64),
            )
        else:
            answer = self.answer(t)
            answer.rejected, answer.estimate_track_id = np.ones(1, bool), np.full(1, -1, np.int64)
        return answer

    @property
    def _answering(self) -> _Engine:
        return self._engine if self._side is None else self._side

    def answer(self, t) -> TrackAnswer:
        """Filtered predictions at times not before the latest accepted estimate ("extrapolated" past it).

        Shapes: t scalar or (N,) s -> TrackAnswer (N answers, M = 0 estimates).
        """
        query_t = check_times("OnlineTracker.answer", "t", np.atleast_1d(np.asarray(t, np.float64)))
        answer = empty_answer(query_t.shape[0], 0)
        eng = self._answering
        if eng.track < 0:
            return answer
        if (query_t < eng.t_acc - FRAME_TOL_S).any():
            raise ValueError(
                f"OnlineTracker.answer: t: expected >= the latest accepted estimate's {eng.t_acc}, "
                f"found {query_t.min()} (a causal tracker cannot look back; use smooth())"
            )
        n = query_t.shape[0]
        rows = np.arange(n)
        x, P = np.broadcast_to(eng.x, (n, *eng.x.shape)), np.broadcast_to(eng.P, (n, *eng.P.shape))
        _causal_answer(x, P, np.full(n, eng.t_acc), np.full(n, eng.track), query_t, self.config, answer, rows)
        return answer
