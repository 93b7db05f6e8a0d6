"""A flight's line residual as a Gaussian process (prinet.train.flight_residuals): its fit and its conditional."""

import numpy as np
import pytest

from prinet.train.flight_residuals import FlightResiduals, fit_flight_residuals


def drifting_residuals(model, flights, per, rng, step=0.2):
    """Residuals drawn from ``model`` (:class:`FlightResiduals`) on ``flights`` flights of ``per`` frames ``step`` s
    apart: the groups, times and residuals (N,)."""
    t = np.arange(per) * step
    cov = model.cov(t, t) + model.frame**2 * np.eye(per)
    resid = rng.multivariate_normal(np.zeros(per), cov, size=flights).ravel()
    return np.repeat(np.arange(flights), per), np.tile(t, flights), resid


def test_the_residual_model_is_fitted_by_its_likelihood():
    """Drawn from a known process, the fit finds it; the offset alone is found so too; one flight is too few."""
    rng = np.random.default_rng(8)
    truth = FlightResiduals(0.03, 0.06, 1.2, 0.025)
    groups, t, resid = drifting_residuals(truth, 300, 30, rng)
    fit = fit_flight_residuals(resid, groups, t)
    assert fit.local == pytest.approx(0.06, rel=0.15) and fit.tau_s == pytest.approx(1.2, rel=0.3)
    assert fit.frame == pytest.approx(0.025, rel=0.1) and fit.flight == pytest.approx(0.03, rel=0.3)
    offset = FlightResiduals(0.04, 0.0, 1.0, 0.07)
    groups, t, resid = drifting_residuals(offset, 300, 25, rng)
    fit = fit_flight_residuals(resid, groups, t)
    assert fit.flight == pytest.approx(0.04, rel=0.15) and fit.frame == pytest.approx(0.07, rel=0.05)
    assert fit.local < 0.02  # nothing drifts
    assert fit_flight_residuals(resid[:25], groups[:25], t[:25]) is None


def test_a_drifting_residual_is_predicted_from_the_flight_s_other_frames():
    """The prediction is the Gaussian conditional mean, checked by a direct solve per row: offline from every
    other measured frame, online from those before; the offset alone is the others' sum over n + k."""
    rng = np.random.default_rng(3)
    model = FlightResiduals(0.03, 0.06, 1.2, 0.025)
    t = np.sort(rng.uniform(0, 6, 23))
    seen = rng.random(23) < 0.7
    y = rng.normal(size=(23, 2))
    prior = model.flight**2 + model.local**2 + model.frame**2
    for cumulative in (False, True):
        got, var = model.conditional(t, seen, y, cumulative)
        for i in range(23):
            others = np.flatnonzero(seen & (np.arange(23) != i) & ((np.arange(23) < i) | (not cumulative)))
            if len(others) == 0:
                np.testing.assert_array_equal(got[i], 0.0)
                assert var[i] == pytest.approx(prior)
                continue
            c = model.cov(t[others], t[others]) + model.frame**2 * np.eye(len(others))
            k = model.cov(t[i : i + 1], t[others])
            expected = k @ np.linalg.solve(c, y[others])
            np.testing.assert_allclose(got[i], expected[0], rtol=1e-6, atol=1e-9)
            assert var[i] == pytest.approx(prior - (k @ np.linalg.solve(c, k.T))[0, 0], rel=1e-6)
    with pytest.raises(ValueError, match="time order"):
        model.conditional(t[::-1], seen, y, cumulative=True)
    k = 2.0
    got = FlightResiduals.shrinkage(k).conditional(t, seen, y[:, :1])[0][:, 0]
    n = seen.sum() - seen  # the other measured frames
    np.testing.assert_allclose(got, (y[seen, 0].sum() - np.where(seen, y[:, 0], 0)) / (n + k))
    # a view emptied between measured frames: the drift reads it far better than the flight's mean does
    groups, times, resid = drifting_residuals(model, 200, 30, rng)
    near = far = 0.0
    for g in range(200):
        rows = groups == g
        known = np.ones(30, bool)
        known[15] = False
        near += (model.conditional(times[rows], known, resid[rows, None])[0][15, 0] - resid[rows][15]) ** 2
        mean = FlightResiduals.shrinkage((model.frame**2 + model.local**2) / model.flight**2)
        far += (mean.conditional(times[rows], known, resid[rows, None])[0][15, 0] - resid[rows][15]) ** 2
    assert near < 0.6 * far
