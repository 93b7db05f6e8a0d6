"""How a type's box line is off along one flight: its log-depth residual as a Gaussian process in time.

The drone is seen at its own attitudes and heading, which turn slowly, so the residual of its type's line
(:mod:`prinet.train.typed_box`) is correlated between a flight's frames: 0.66 at 0.2 s apart, 0.13 at 1 s on the
full-resolution held-out flights. :class:`FlightResiduals` is the process (a flight's offset, a part that decays as
``exp(-dt / tau_s)``, each frame's own); :func:`fit_flight_residuals` fits it by maximum likelihood on training
flights. Its conditional at each frame from the flight's frames with a LiDAR point (offline: every other one, in
closed form; online: those before it, by the process' Kalman filter) is the mean that shifts the line there and
the variance that says how sure that shift is.

Shapes: t, seen (N,) one flight's rows; y (N, K) K signals
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.optimize import minimize

#: The longest run of a flight's frames the fit of :class:`FlightResiduals` takes at once (a longer flight is fitted
#: in such pieces, each its own offset: the fit's cost grows with the cube of a piece's length).
FIT_PIECE = 256


@dataclass(frozen=True)
class FlightResiduals:
    """The line's log-depth residuals along a flight, a Gaussian process in time ``t`` (s): a flight's offset (sd
    ``flight``), a part correlated as ``exp(-|dt| / tau_s)`` (sd ``local``), each frame's own (sd ``frame``).
    Its conditional at a frame from the flight's other measured frames is :meth:`conditional`."""

    flight: float
    local: float
    tau_s: float
    frame: float

    @classmethod
    def shrinkage(cls, k: float) -> FlightResiduals:
        """The offset alone, ``frame^2 / flight^2 = k``: the prediction is the others' sum over ``n + k``."""
        return cls(1.0, 0.0, 1.0, float(np.sqrt(k)))

    def cov(self, t_a: np.ndarray, t_b: np.ndarray) -> np.ndarray:
        """The covariance of the residuals at times ``t_a`` and ``t_b`` without each frame's own part (that of two
        distinct frames). Shapes: (A,), (B,) -> (A, B)."""
        dt = np.abs(np.subtract.outer(t_a, t_b))
        return self.flight**2 + self.local**2 * np.exp(-dt / self.tau_s)

    def _noisy(self, t: np.ndarray) -> np.ndarray:
        """The covariance of the measured residuals at ``t``, each frame's own in (and a jitter for a flight whose
        frames share everything)."""
        c = self.cov(t, t)
        return c + (self.frame**2 + 1e-9 * (self.flight**2 + self.local**2 + 1e-6)) * np.eye(len(t))

    def conditional(
        self, t: np.ndarray, seen: np.ndarray, y: np.ndarray, cumulative: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """The mean (N, K) of each row's residual given the ``seen`` rows' ``y`` (each column a signal; the mean is
        linear in it), the row's own left out, and its variance (N,) about that mean (its own frame's part in: how far
        a line shifted so is to be trusted, small between measured frames, the whole prior where none informs it),
        from one solve; ``cumulative``: from the seen rows before it alone (rows in time order). The mean is 0 where
        none informs it. Shapes: t, seen (N,); y (N, K) -> (N, K), (N,)."""
        t, seen, y = np.asarray(t, np.float64), np.asarray(seen, bool), np.asarray(y, np.float64)
        if cumulative:
            return self._filtered(t, seen, y)
        out = np.zeros(y.shape)
        var = np.full(len(t), self.flight**2 + self.local**2 + self.frame**2)
        s = np.flatnonzero(seen)
        if len(s) == 0:
            return out, var
        factor = cho_factor(self._noisy(t[s]), lower=True)
        alpha = cho_solve(factor, y[s])  # (M, K)
        cross = self.cov(t[~seen], t[s])  # (U, M)
        out[~seen] = cross @ alpha
        var[~seen] -= np.einsum("um,mu->u", cross, cho_solve(factor, cross.T))
        inv_diag = np.diag(cho_solve(factor, np.eye(len(s))))
        out[s] = y[s] - alpha / inv_diag[:, None]  # leave one out (Rasmussen & Williams eq. 5.12)
        var[s] = 1.0 / inv_diag
        return out, var

    def _filtered(self, t: np.ndarray, seen: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`conditional` from the rows before each (``cumulative``): the Kalman filter of the process'
        state (the offset, the drift), whose prediction before each row's own update is that row's; O(N), exactly
        the Gaussian conditional of the offline case."""
        if np.any(np.diff(t) < 0):
            raise ValueError("a causal flight shift needs its rows in time order")
        out, var = np.zeros(y.shape), np.zeros(len(t))
        offset, drift = np.zeros(y.shape[1]), np.zeros(y.shape[1])  # the state's mean, per signal
        p00, p01, p11 = self.flight**2, 0.0, self.local**2  # its covariance
        for i in range(len(t)):
            if i:
                a = np.exp(-(t[i] - t[i - 1]) / self.tau_s)
                drift *= a
                p01, p11 = a * p01, a * a * p11 + self.local**2 * (1 - a * a)
            out[i] = offset + drift
            h0, h1 = p00 + p01, p01 + p11  # H P: the residual is the offset plus the drift
            var[i] = h0 + h1 + self.frame**2
            if seen[i]:
                innovation_var = max(var[i], 1e-30)
                gain0, gain1 = h0 / innovation_var, h1 / innovation_var
                innovation = y[i] - out[i]
                offset, drift = offset + gain0 * innovation, drift + gain1 * innovation
                p00, p01, p11 = p00 - gain0 * h0, p01 - gain0 * h1, p11 - gain1 * h1
        return out, var

    def to_dict(self) -> dict:
        return {"flight_sd": self.flight, "local_sd": self.local, "tau_s": self.tau_s, "frame_sd": self.frame}

    @classmethod
    def from_dict(cls, d: dict) -> FlightResiduals:
        out = cls(*(float(d[k]) for k in ("flight_sd", "local_sd", "tau_s", "frame_sd")))
        values = np.array([out.flight, out.local, out.tau_s, out.frame])
        if not (np.isfinite(values).all() and (values >= 0).all() and out.tau_s > 0):
            raise ValueError(f"expected finite sds >= 0 and tau_s > 0, found {out.to_dict()}")
        return out


def fit_flight_residuals(resid: np.ndarray, groups: np.ndarray, t: np.ndarray) -> FlightResiduals | None:
    """The :class:`FlightResiduals` of residuals ``resid`` (N,) of flights ``groups`` at times ``t`` (N,) s, by
    maximum likelihood (each flight in pieces of at most :data:`FIT_PIECE` frames); ``None`` under two flights.
    Shapes: (N,), (N,), (N,)."""
    resid, groups, t = (np.asarray(a) for a in (resid, groups, t))
    names = np.unique(groups)
    if len(names) < 2 or len(resid) <= len(names):
        return None
    pieces = []
    for g in names:
        rows = np.flatnonzero(groups == g)
        rows = rows[np.argsort(t[rows], kind="stable")]
        pieces += [rows[i : i + FIT_PIECE] for i in range(0, len(rows), FIT_PIECE)]
    sd = float(np.std(resid)) + 1e-6
    step = float(np.median(np.concatenate([np.diff(t[p]) for p in pieces if len(p) > 1] or [np.ones(1)])))

    def nll(log_p: np.ndarray) -> float:
        model = FlightResiduals(*np.exp(log_p))
        total = 0.0
        for p in pieces:
            low = np.linalg.cholesky(model._noisy(t[p].astype(np.float64)))
            w = solve_triangular(low, resid[p].astype(np.float64), lower=True)
            total += 0.5 * w @ w + np.log(np.diag(low)).sum()
        return total

    start = np.log([sd / 2, sd / 2, 5 * max(step, 1e-3), sd / 2])
    fit = minimize(nll, start, method="Nelder-Mead", options={"maxiter": 4000, "xatol": 1e-4, "fatol": 1e-6})
    return FlightResiduals(*(float(v) for v in np.exp(fit.x)))


__all__ = ["FIT_PIECE", "FlightResiduals", "fit_flight_residuals"]
