"""Seeded synthetic estimate streams for the tracker tests (truth known, noise Gaussian and stated)."""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_continuous_white_noise
from scipy.linalg import block_diag


def model_matrices(motion: str, dt: float, density: float) -> tuple[np.ndarray, np.ndarray]:
    """Textbook (F, Q) per axis, written out here rather than taken from prinet.track. Shapes: (d, d)."""
    if motion == "cv":
        F = np.array([[1.0, dt], [0.0, 1.0]])
        return F, Q_continuous_white_noise(dim=2, dt=dt, spectral_density=density)
    F = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    return F, Q_continuous_white_noise(dim=3, dt=dt, spectral_density=density)


def sample_model(motion, density, init_sigmas, t, rng) -> np.ndarray:
    """Positions of a trajectory drawn from the tracker's own prior, at times ``t``.

    The first position is arbitrary; higher derivatives start from N(0, init_sigmas^2), as the tracker
    assumes, so its answers should be calibrated. Shapes: t (M,) sorted -> (M, 3).
    """
    d = 2 if motion == "cv" else 3
    state = np.zeros((3, d))
    state[:, 0] = rng.uniform(-20, 20, size=3)
    for i, s in enumerate(init_sigmas[: d - 1]):
        state[:, i + 1] = rng.normal(0.0, s, size=3)
    truth = np.empty((len(t), 3))
    truth[0] = state[:, 0]
    for k in range(1, len(t)):
        F, Q = model_matrices(motion, t[k] - t[k - 1], density)
        noise = rng.multivariate_normal(np.zeros(d), Q, size=3)  # (3, d)
        state = state @ F.T + noise
        truth[k] = state[:, 0]
    return truth


def filterpy_run(motion, density, init_sigmas, t, pos, sigma, query_t=()):
    """filterpy KalmanFilter over the estimates with query times inserted as predict-only steps
    (update(None)), then its rts_smoother. The state is [px, vx, py, vy, pz, vz] (cv) or with accelerations.

    Shapes: t (M,) sorted, pos/sigma (M, 3), query_t (N,) -> times (K,), is_query (K,), filtered x (K, 3d),
    filtered P (K, 3d, 3d), smoothed x, smoothed P (K = M + N; a query at an estimate's time comes after it).
    """
    from filterpy.kalman import KalmanFilter

    d = 2 if motion == "cv" else 3
    events = sorted([(tk, 0, k) for k, tk in enumerate(t)] + [(tq, 1, i) for i, tq in enumerate(query_t)])
    kf = KalmanFilter(dim_x=3 * d, dim_z=3)
    kf.H = np.zeros((3, 3 * d))
    kf.H[[0, 1, 2], [0, d, 2 * d]] = 1.0
    x0 = np.zeros(3 * d)
    x0[::d] = pos[0]
    kf.x = x0[:, None]
    p0 = np.zeros((3, d))
    p0[:, 0] = sigma[0] ** 2
    p0[:, 1:] = np.asarray(init_sigmas[: d - 1]) ** 2
    kf.P = np.diag(p0.reshape(-1))
    assert events[0][1] == 0, "the reference starts at the first estimate"
    xs, Ps, Fs, Qs, times, is_query = [], [], [], [], [], []
    t_prev = events[0][0]
    for n, (tk, kind, k) in enumerate(events):
        F1, Q1 = model_matrices(motion, tk - t_prev, density)
        F, Q = block_diag(F1, F1, F1), block_diag(Q1, Q1, Q1)
        if n > 0:
            kf.predict(F=F, Q=Q)
            if kind == 0:
                kf.update(pos[k], R=np.diag(sigma[k] ** 2))
            else:
                kf.update(None)
        xs.append(kf.x[:, 0].copy())
        Ps.append(kf.P.copy())
        Fs.append(F)
        Qs.append(Q)
        times.append(tk)
        is_query.append(kind == 1)
        t_prev = tk
    Xs, Pf = np.array(xs), np.array(Ps)
    # KalmanFilter.rts_smoother uses Fs[k + 1], Qs[k + 1] to step from k to k + 1, as stored here
    xsm, Psm, _, _ = kf.rts_smoother(Xs[:, :, None], Pf, Fs=Fs, Qs=Qs)
    return np.array(times), np.array(is_query), Xs, Pf, xsm[:, :, 0], Psm


def stream_times(n: int, rate_hz: float, jitter_s: float, rng, t0: float = 100.0) -> np.ndarray:
    """``n`` increasing estimate times near ``rate_hz`` with uniform jitter."""
    return t0 + np.arange(n) / rate_hz + rng.uniform(-jitter_s, jitter_s, size=n)


def messy_stream(rng):
    """Estimates of a Trajectory.generate flight (5-40 m) with everything the tracker handles: a wrong
    first detection, gross outliers, two estimates at one time, a biased image-only stretch (8 m off in
    x), a 4 s gap; queries at random times and at some estimate times.

    Shapes: t (M,) sorted, pos/sigma (M, 3), query_t (N,) sorted.
    """
    from prinet.data.sim.trajectory import Trajectory, TrajectoryConfig

    traj = Trajectory.generate(TrajectoryConfig(range_m=(5.0, 40.0)), 100.0, 25.0, rng)
    t = stream_times(200, 10.0, 0.02, rng)
    t = t[(t < t[0] + 10.0) | (t > t[0] + 14.0)]
    t = np.sort(np.append(t, t[30]))
    truth = traj.position(t)
    image = (t > t[0] + 4.0) & (t < t[0] + 7.0)
    sigma = np.where(image[:, None], 2.5, 0.1) * np.ones((1, 3))
    noise = rng.normal(size=truth.shape) * np.where(image[:, None], 1.0, 0.1)
    pos = truth + noise + image[:, None] * [8.0, 0.0, 0.0]
    pos[0] += [15.0, 0.0, 0.0]
    for k in (20, 90, 150):
        pos[k] += rng.uniform(10.0, 20.0) * rng.choice([-1.0, 1.0], size=3)
    query_t = np.sort(np.concatenate([rng.uniform(t[0] - 1.0, t[-1] + 2.0, 80), t[[5, 30, 60, 140]]]))
    return t, pos, sigma, query_t
