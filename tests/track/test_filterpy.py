"""The forward filter and the RTS smoother equal filterpy's KalmanFilter / rts_smoother on one model."""

from __future__ import annotations

import numpy as np
import pytest

from prinet.track import TrackConfig, filter_forward, forward_pass, rts_backward, smooth
from tests.track.flights import filterpy_run, sample_model, stream_times

INIT = (2.0, 1.5)  # velocity, acceleration sigmas of both


def _data(motion: str, seed: int):
    rng = np.random.default_rng(seed)
    config = TrackConfig(
        motion=motion,
        accel_sigma=0.7,
        init_velocity_sigma=INIT[0],
        init_accel_sigma=INIT[1],
        max_extrapolation_s=1e9,  # filterpy predicts without a cap
    )
    t = stream_times(80, 10.0, 0.03, rng)
    t[40] = t[39]  # two estimates at one time: two sequential updates in both
    sigma = np.where(rng.random((80, 1)) < 0.5, 0.1, 2.5) * rng.uniform(0.7, 1.3, size=(80, 3))
    pos = sample_model(motion, config.noise_density, INIT, t, rng) + rng.normal(size=(80, 3)) * sigma
    query_t = np.sort(np.concatenate([rng.uniform(t[0], t[-1] + 1.5, 30), t[[3, 17, 40]]]))
    return config, t, pos, sigma, query_t


@pytest.mark.parametrize("motion", ["cv", "ca"])
def test_states_equal_filterpy(motion):
    config, t, pos, sigma, _ = _data(motion, 0)
    _, _, xf_ref, Pf_ref, xs_ref, Ps_ref = filterpy_run(motion, config.noise_density, INIT, t, pos, sigma)
    rec = forward_pass(t, pos, sigma, config)
    xs, Ps = rts_backward(rec, config)
    d, m = config.state_dim, t.size
    assert rec.accepted.all() and (rec.track == 0).all()
    np.testing.assert_allclose(rec.xf.reshape(m, 3 * d), xf_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(xs.reshape(m, 3 * d), xs_ref, rtol=0, atol=1e-9)
    for axis in range(3):
        block = slice(axis * d, (axis + 1) * d)
        np.testing.assert_allclose(rec.Pf[:, axis], Pf_ref[:, block, block], rtol=0, atol=1e-9)
        np.testing.assert_allclose(Ps[:, axis], Ps_ref[:, block, block], rtol=0, atol=1e-9)
    # the reference's cross-axis blocks stay zero, which is what lets the tracker hold axes apart
    mask = np.kron(np.eye(3), np.ones((d, d))) == 0
    assert np.abs(Ps_ref[:, mask]).max() < 1e-12


@pytest.mark.parametrize("motion", ["cv", "ca"])
def test_query_answers_equal_filterpy_with_inserted_steps(motion):
    config, t, pos, sigma, query_t = _data(motion, 1)
    _, is_query, xf_ref, Pf_ref, xs_ref, Ps_ref = filterpy_run(
        motion, config.noise_density, INIT, t, pos, sigma, query_t
    )
    d = config.state_dim
    pos_idx = np.arange(3) * d
    smoothed = smooth(t, pos, sigma, query_t, config)
    causal = filter_forward(t, pos, sigma, query_t, config)
    for ans, x_ref, P_ref in ((smoothed, xs_ref, Ps_ref), (causal, xf_ref, Pf_ref)):
        np.testing.assert_allclose(ans.position, x_ref[is_query][:, pos_idx], rtol=0, atol=1e-9)
        var_ref = P_ref[is_query][:, pos_idx, pos_idx]
        np.testing.assert_allclose(ans.sigma, np.sqrt(var_ref), rtol=0, atol=1e-9)
    after = query_t > t[-1]
    assert after.sum() >= 3 and (smoothed.source[after] == "extrapolated").all()
    assert set(smoothed.source[~after]) == {"frame", "track"}
