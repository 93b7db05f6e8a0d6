"""The offline tracker: the gated forward filter, a Rauch-Tung-Striebel backward pass, answers anywhere.

A query between two accepted estimates of a track is answered as if it had been a prediction-only step of
the filter between them: predict the earlier filtered state to the query (x_f, P_f), then one RTS step
against the later smoothed state (Rauch, Tung & Striebel, AIAA J. 3(8), 1965; Saerkkae, *Bayesian
Filtering and Smoothing*, 2013, section 8.2):

    P_p = F P_f F^T + Q,  C = P_f F^T P_p^-1,  x_s = x_f + C (x_s' - F x_f),  P_s = P_f + C (P_s' - P_p) C^T

which equals inserting the query into the chain (the inserted step changes no other state), so all
queries are answered at once. Queries outside every track are extrapolated from the nearest track end
(between two tracks: from both ends, fused).
"""

from __future__ import annotations

import numpy as np

from prinet.track.answer import (
    EXTRAPOLATED,
    FRAME,
    FRAME_TOL_S,
    TRACK,
    TrackAnswer,
    check_estimates,
    check_times,
    empty_answer,
)
from prinet.track.forward import ForwardPass, extrapolate, forward_pass
from prinet.track.model import TrackConfig, process_noise, transition


def rts_backward(rec: ForwardPass, config: TrackConfig) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed states at the accepted steps of a forward pass, each track on its own (NaN elsewhere).

    Shapes: ForwardPass over M steps -> xs (M, 3, d), Ps (M, 3, d, d).
    """
    xs, Ps = np.full_like(rec.xf, np.nan), np.full_like(rec.Pf, np.nan)
    acc = np.flatnonzero(rec.accepted)
    xs[acc], Ps[acc] = rec.xf[acc], rec.Pf[acc]  # a track's last step: smoothed = filtered
    a, b = acc[:-1], acc[1:]
    keep = rec.track[a] == rec.track[b]
    a, b = a[keep], b[keep]
    if a.size == 0:
        return xs, Ps
    F = transition(rec.t[b] - rec.t[a], config.state_dim)[:, None]  # (n, 1, d, d)
    Ct = np.linalg.solve(rec.Pp[b], F @ rec.Pf[a])  # C^T = Pp^-1 F Pf (Pp symmetric), (n, 3, d, d)
    C = Ct.swapaxes(-1, -2)
    gain_mean = rec.xf[a] - (C @ rec.xp[b][..., None])[..., 0]  # x_s[a] = gain_mean + C x_s[b]
    gain_cov = rec.Pf[a] - C @ rec.Pp[b] @ Ct  # P_s[a] = gain_cov + C P_s[b] C^T
    # walk back over each run of consecutive pairs (one track) on compact arrays
    n = a.size
    x_run, P_run = np.empty((n + 1, *xs.shape[1:])), np.empty((n + 1, *Ps.shape[1:]))
    ends = np.flatnonzero(np.append(a[1:] != b[:-1], True))  # last pair of each run
    first = 0
    for end in ends:
        x_run[end + 1], P_run[end + 1] = rec.xf[b[end]], rec.Pf[b[end]]
        for i in range(end, first - 1, -1):
            x_run[i] = gain_mean[i] + (C[i] @ x_run[i + 1][..., None])[..., 0]
            P_run[i] = gain_cov[i] + C[i] @ P_run[i + 1] @ Ct[i]
        xs[a[first : end + 1]], Ps[a[first : end + 1]] = x_run[first : end + 1], P_run[first : end + 1]
        first = end + 1
    return xs, Ps


def _interpolate(rec: ForwardPass, xs, Ps, a, b, query_t, config: TrackConfig):
    """Smoothed position and variance at queries strictly between accepted steps ``a`` and ``b`` (n,)."""
    d, q = config.state_dim, config.noise_density
    tau1, tau2 = query_t - rec.t[a], rec.t[b] - query_t
    F1, F2 = transition(tau1, d)[:, None], transition(tau2, d)[:, None]  # (n, 1, d, d)
    # what the chain's link a -> b holds beyond the model (a forced re-initialisation's widened position
    # variance, else ~0), spread over the link in proportion to time
    dt = rec.t[b] - rec.t[a]
    F_ab = transition(dt, d)[:, None]
    extra = rec.Pp[b] - F_ab @ rec.Pf[a] @ F_ab.swapaxes(-1, -2) - process_noise(dt, d, q)[:, None]
    share = (tau1 / dt)[:, None, None, None]
    xq = (F1 @ rec.xf[a][..., None])[..., 0]  # (n, 3, d) filtered prediction at the query
    Pq = F1 @ rec.Pf[a] @ F1.swapaxes(-1, -2) + process_noise(tau1, d, q)[:, None] + share * extra
    F2Pq = F2 @ Pq
    # the prediction of b from the query
    Pp = F2Pq @ F2.swapaxes(-1, -2) + process_noise(tau2, d, q)[:, None] + (1 - share) * extra
    Ct = np.linalg.solve(Pp, F2Pq)
    C = Ct.swapaxes(-1, -2)
    x = xq + (C @ (xs[b] - (F2 @ xq[..., None])[..., 0])[..., None])[..., 0]
    P = Pq + C @ (Ps[b] - Pp) @ Ct
    return x[..., 0], P[..., 0, 0]


def answer_smoothed(rec: ForwardPass, xs, Ps, query_t: np.ndarray, config: TrackConfig) -> TrackAnswer:
    """Answers at ``query_t`` (N,) from a forward pass and its smoothed states (per-input fields unset)."""
    n = query_t.shape[0]
    answer = empty_answer(n, 0)
    acc = np.flatnonzero(rec.accepted)
    if acc.size == 0 or n == 0:
        return answer
    ta, tr = rec.t[acc], rec.track[acc]
    last = acc.size - 1
    right = np.searchsorted(ta, query_t, side="right")  # accepted estimates at or before: right
    j = right - 1
    below, above = np.clip(j, 0, last), np.clip(right, 0, last)
    answer.gap_s = np.minimum(np.abs(query_t - ta[below]), np.abs(ta[above] - query_t))

    hi = np.searchsorted(ta, query_t + FRAME_TOL_S, side="right") - 1  # the last of duplicates
    hi_c = np.clip(hi, 0, last)
    frame = (hi >= 0) & (ta[hi_c] >= query_t - FRAME_TOL_S)
    inside = ~frame & (j >= 0) & (right <= last) & (tr[below] == tr[above])
    outside = ~frame & ~inside

    rows = np.flatnonzero(frame)
    k = acc[hi_c[rows]]
    answer.position[rows], answer.sigma[rows] = xs[k, :, 0], np.sqrt(Ps[k, :, 0, 0])
    answer.source[rows], answer.track_id[rows] = FRAME, rec.track[k]

    rows = np.flatnonzero(inside)
    a, b = acc[below[rows]], acc[above[rows]]
    pos, var = _interpolate(rec, xs, Ps, a, b, query_t[rows], config)
    answer.position[rows], answer.sigma[rows] = pos, np.sqrt(var)
    answer.source[rows], answer.track_id[rows] = TRACK, rec.track[a]

    rows = np.flatnonzero(outside)
    has_before, has_after = j[rows] >= 0, right[rows] <= last
    ahead = query_t[rows] - ta[below[rows]]  # from the end of the track before (if any)
    back = ta[above[rows]] - query_t[rows]  # from the start of the track after (if any)
    use_before = has_before & (~has_after | (ahead <= back))
    k = acc[np.where(use_before, below[rows], above[rows])]
    pos, var = extrapolate(xs[k], Ps[k], query_t[rows] - rec.t[k], config)
    both = np.flatnonzero(has_before & has_after)  # between two tracks: fuse both ends' predictions
    if both.size and config.fuse_gap_ends:
        k2 = acc[np.where(use_before[both], above[rows[both]], below[rows[both]])]
        pos2, var2 = extrapolate(xs[k2], Ps[k2], query_t[rows[both]] - rec.t[k2], config)
        w = var2 / (var[both] + var2)  # inverse-variance weight of the nearer end
        pos[both] = w * pos[both] + (1 - w) * pos2
        var[both] = var[both] * w
    answer.position[rows], answer.sigma[rows] = pos, np.sqrt(var)
    answer.source[rows], answer.track_id[rows] = EXTRAPOLATED, rec.track[k]
    return answer


def smooth(t, pos, sigma, query_t, config: TrackConfig | None = None) -> TrackAnswer:
    """Offline track of per-frame estimates answered at ``query_t``: gated forward filter + RTS smoother.

    Estimates may come in any order (they are sorted; estimates at one time are fused, each gated).
    A query within ``FRAME_TOL_S`` of an accepted estimate is "frame", between two accepted estimates of a
    track "track", elsewhere "extrapolated" from the nearest track end (capped at ``max_extrapolation_s``,
    see :func:`~prinet.track.forward.extrapolate`); with no accepted estimate every answer is "none" (NaN).

    Shapes: t (M,) s, pos (M, 3) m, sigma (M, 3) m per-axis std, query_t (N,) s -> TrackAnswer.
    """
    config = TrackConfig() if config is None else config
    t, pos, sigma = check_estimates("smooth", t, pos, sigma)
    query_t = check_times("smooth", "query_t", query_t)
    if t.shape[0] == 0:
        return empty_answer(query_t.shape[0], 0)
    order = np.argsort(t, kind="stable")
    rec = forward_pass(t[order], pos[order], sigma[order], config)
    xs, Ps = rts_backward(rec, config)
    answer = answer_smoothed(rec, xs, Ps, query_t, config)
    answer.rejected, answer.estimate_track_id = np.empty(t.shape[0], bool), np.empty(t.shape[0], np.int64)
    answer.rejected[order], answer.estimate_track_id[order] = ~rec.accepted, rec.track
    return answer
