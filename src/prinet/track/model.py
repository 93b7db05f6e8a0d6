"""The tracker's configuration and its motion models: constant velocity and constant acceleration.

The three axes are independent under these models (white noise on the highest derivative, independent per
axis; per-axis measurement sigmas), so a state is held per axis: ``x (3, d)`` with ``d`` = 2 (position,
velocity) or 3 (position, velocity, acceleration), covariance ``P (3, d, d)``. Matrices follow the
continuous white-noise models discretised exactly (Bar-Shalom, Li & Kirubarajan, *Estimation with
Applications to Tracking and Navigation*, 2001, section 6.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MOTIONS = ("cv", "ca")
# Defaults below were chosen by `bench/track.py --sweep` (one field at a time, the others at their
# defaults; bench/results/track_sweep.json) on 12 Trajectory.generate flights (5-40 m, 1-8 m/s; 10 Hz
# estimates: LiDAR-like 0.1 m and biased image-only-like 2.5 m stretches, gaps, 1 % gross outliers),
# minimising the smoothed 3D RMSE over 5 Hz query times; the bench reports on other seeds.
# cv: 0.25/0.5/1/2/4 -> 1.74/1.57/1.51/1.60/1.78 m; ca: 0.25/0.5/1/2 -> 1.51/1.42/1.49/1.72 m.
DEFAULT_ACCEL_SIGMA = {"cv": 1.0, "ca": 0.5}


@dataclass(frozen=True)
class TrackConfig:
    """How the tracker moves, gates, re-initialises and extrapolates (metres, seconds).

    ``accel_sigma`` is the square root of the white-noise spectral density of the highest state derivative:
    acceleration for ``"cv"`` (m/s^2/sqrt(Hz): the velocity random-walks by ``accel_sigma`` m/s in 1 s),
    jerk for ``"ca"`` (m/s^3/sqrt(Hz)); ``None`` takes the measured default of the motion
    (``DEFAULT_ACCEL_SIGMA``). An estimate is rejected when its squared Mahalanobis innovation exceeds
    ``gate_chi2``. A track starts at an estimate with velocity 0 +- ``init_velocity_sigma`` (and
    acceleration 0 +- ``init_accel_sigma`` for ``"ca"``), after a gap over ``max_gap_s`` or when
    ``reinit_after`` consecutive rejected estimates agree with each other (a fresh track from the oldest
    accepts the rest): with ``reinit_merge`` and a current track of at least ``reinit_after`` estimates they
    are forced into the current track instead, when it then accepts them (the oldest forced in as it is,
    or failing that with its position variance widened: the smoother then pulls the end of a biased
    stretch towards them); a current track with fewer estimates is discarded (its estimates count as
    rejected: a wrong first detection). Answers more than ``max_extrapolation_s`` beyond a track's data hold
    the position reached there and grow the sigma by the track's speed times the excess time. With
    ``fuse_gap_ends`` a query between two tracks fuses both ends' extrapolations (inverse variance).

    Measured as for ``DEFAULT_ACCEL_SIGMA`` (RMSE m, cv | ca): max_extrapolation_s 0.5/1/2/inf ->
    1.56/1.51/1.52/1.87 | 1.52/1.42/1.55/2.63; init_velocity_sigma 1/2/5 -> 1.54/1.51/1.50 |
    1.39/1.42/1.46 (2: a fast drone still starts, see ``REINIT_VELOCITY_SCALE``); init_accel_sigma
    1/3/10 -> 1.42/1.42/1.42 (ca); reinit_after 2/3/5 -> 1.50/1.51/1.51 | 1.41/1.42/1.50 (3: two agreeing
    wrong detections are not enough); reinit_merge off/on 1.55/1.51 | 1.52/1.42; fuse_gap_ends off/on
    1.85/1.51 | 1.69/1.42; max_gap_s 1/3/10 -> 1.52/1.51/1.37 | 1.44/1.42/1.26 (3 s kept as specified;
    offline, 10 s bridges gaps better).
    """

    motion: str = "cv"
    accel_sigma: float | None = None
    gate_chi2: float = 16.27
    max_gap_s: float = 3.0
    max_extrapolation_s: float = 1.0
    init_velocity_sigma: float = 2.0
    init_accel_sigma: float = 3.0
    reinit_after: int = 3
    reinit_merge: bool = True
    fuse_gap_ends: bool = True

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS:
            raise ValueError(f"TrackConfig.motion: expected one of {MOTIONS}, found {self.motion!r}")
        for name in ("gate_chi2", "max_gap_s", "init_velocity_sigma", "init_accel_sigma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"TrackConfig.{name}: expected a positive finite number, found {value}")
        if self.accel_sigma is not None and not (math.isfinite(self.accel_sigma) and self.accel_sigma > 0):
            raise ValueError(f"TrackConfig.accel_sigma: expected None or > 0, found {self.accel_sigma}")
        if not self.max_extrapolation_s >= 0:
            raise ValueError(
                f"TrackConfig.max_extrapolation_s: expected >= 0, found {self.max_extrapolation_s}"
            )
        if not (isinstance(self.reinit_after, int) and self.reinit_after >= 1):
            raise ValueError(f"TrackConfig.reinit_after: expected an int >= 1, found {self.reinit_after!r}")

    @property
    def state_dim(self) -> int:
        """States per axis: 2 (position, velocity) for cv, 3 (plus acceleration) for ca."""
        return 2 if self.motion == "cv" else 3

    @property
    def noise_density(self) -> float:
        """``accel_sigma ** 2`` with the default resolved: m^2/s^3 (cv) or m^2/s^5 (ca)."""
        sigma = DEFAULT_ACCEL_SIGMA[self.motion] if self.accel_sigma is None else self.accel_sigma
        return float(sigma) ** 2


def _exponents(d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    i, j = np.indices((d, d))
    f_pow = np.clip(j - i, 0, None)
    f_den = np.array([[math.factorial(p) for p in row] for row in f_pow], np.float64)
    f_mask = (j >= i).astype(np.float64)
    n = d - 1
    q_pow = 2 * n + 1 - i - j
    q_den = np.array(
        [
            [math.factorial(n - a) * math.factorial(n - b) * (2 * n + 1 - a - b) for b in range(d)]
            for a in range(d)
        ],
        np.float64,
    )
    return f_pow, f_mask / f_den, q_pow, 1.0 / q_den


_TABLES = {d: _exponents(d) for d in (2, 3)}
_POWERS = {d: np.arange(2 * d, dtype=np.float64) for d in (2, 3)}


def step_matrices(dt: float, d: int, density: float) -> tuple[np.ndarray, np.ndarray]:
    """``transition(dt)`` and ``process_noise(dt)`` for one scalar ``dt >= 0`` (the filter's inner loop:
    one power per exponent, then table look-ups). Shapes: -> F (d, d), Q (d, d).
    """
    f_pow, f_coef, q_pow, q_coef = _TABLES[d]
    powers = dt ** _POWERS[d]  # (2d,) dt^0 .. dt^(2d-1)
    return powers[f_pow] * f_coef, powers[q_pow] * q_coef * density


def transition(dt: np.ndarray | float, d: int) -> np.ndarray:
    """State transition over ``dt`` seconds (negative: backwards): ``F[i, j] = dt^(j-i) / (j-i)!``.

    Shapes: dt (...) -> (..., d, d).
    """
    f_pow, f_coef, _, _ = _TABLES[d]
    dt = np.asarray(dt, np.float64)[..., None, None]
    return dt**f_pow * f_coef


def process_noise(dt: np.ndarray | float, d: int, density: float) -> np.ndarray:
    """Discretised white-noise covariance over ``|dt|``; for ``dt < 0`` the time-reversed one (odd-even
    cross terms change sign), which is what backward prediction from a state adds.

    ``Q[i, j] = q |dt|^(2n+1-i-j) / ((n-i)! (n-j)! (2n+1-i-j))`` with ``n = d - 1``.
    Shapes: dt (...) -> (..., d, d).
    """
    _, _, q_pow, q_coef = _TABLES[d]
    dt = np.asarray(dt, np.float64)[..., None, None]
    # -Q(-|dt|) for dt < 0: (-1)^(i+j) Q(|dt|)
    return density * np.abs(dt) ** q_pow * q_coef * np.where(dt < 0, -1.0, 1.0) ** (q_pow + 1)


def initial_state(
    z: np.ndarray, r: np.ndarray, config: TrackConfig, velocity_scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """The state of a track that starts at one estimate: position ``z``, velocity (and acceleration) zero,
    the velocity sigma ``velocity_scale * init_velocity_sigma``.

    Shapes: z (3,), r (3,) measurement variances -> x (3, d), P (3, d, d).
    """
    d = config.state_dim
    x = np.zeros((3, d))
    x[:, 0] = z
    P = np.zeros((3, d, d))
    P[:, 0, 0] = r
    P[:, 1, 1] = (velocity_scale * config.init_velocity_sigma) ** 2
    if d == 3:
        P[:, 2, 2] = config.init_accel_sigma**2
    return x, P
