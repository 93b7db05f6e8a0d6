"""smooth(): accuracy and calibration on synthetic streams, gating, tracks, extrapolation, input handling."""

from __future__ import annotations

import numpy as np
import pytest

from prinet.track import TrackConfig, smooth
from tests.track.flights import sample_model, stream_times

MOTIONS = ["cv", "ca"]


def _line(n=300, noise=0.3, seed=0):
    rng = np.random.default_rng(seed)
    t = stream_times(n, 10.0, 0.01, rng, t0=0.0)
    p0, v = np.array([10.0, 5.0, 20.0]), np.array([3.0, -1.5, 0.8])
    pos = p0 + t[:, None] * v + rng.normal(size=(n, 3)) * noise
    return t, pos, np.full((n, 3), noise), (lambda tq: p0 + np.asarray(tq)[:, None] * v)


@pytest.mark.parametrize("motion", MOTIONS)
def test_straight_line_rmse_below_per_frame_noise(motion):
    t, pos, sigma, truth = _line()
    query_t = np.arange(0.5, 29.5, 0.2) + 0.013  # 5 Hz labels on their own clock
    ans = smooth(t, pos, sigma, query_t, TrackConfig(motion=motion))
    rmse = np.sqrt(np.mean((ans.position - truth(query_t)) ** 2))  # per axis
    # measured 0.093 (cv), 0.073 (ca) against 0.3 per frame
    assert rmse < 0.12
    assert (ans.source == "track").all() and not ans.rejected.any()


@pytest.mark.parametrize("motion", MOTIONS)
def test_normalised_errors_are_calibrated(motion):
    """Truth drawn from the model, estimates in two regimes (0.1 m and 2.5 m): answers between estimates
    are within 1 sigma 68.3 % and within 2 sigma 95.4 % of the time (measured 0.678/0.955 cv,
    0.686/0.941 ca over 3600 x 3 normalised errors)."""
    rng = np.random.default_rng(0)
    config = TrackConfig(motion=motion, accel_sigma=0.8, init_velocity_sigma=2.0, init_accel_sigma=1.0)
    z, n_rejected = [], 0
    for _ in range(40):
        t = stream_times(100, 10.0, 0.02, rng)
        query_t = np.sort(rng.uniform(t[0], t[-1], 30))
        times = np.concatenate([t, query_t])
        order = np.argsort(times)
        truth = np.empty((130, 3))
        truth[order] = sample_model(motion, config.noise_density, (2.0, 1.0), times[order], rng)
        sigma = np.where(rng.random((100, 1)) < 0.5, 0.1, 2.5) * np.ones((1, 3))
        ans = smooth(t, truth[:100] + rng.normal(size=(100, 3)) * sigma, sigma, query_t, config)
        z.append((ans.position - truth[100:]) / ans.sigma)
        n_rejected += int(ans.rejected.sum())
    z = np.concatenate(z)
    assert abs(np.mean(np.abs(z) < 1) - 0.683) < 0.03
    assert abs(np.mean(np.abs(z) < 2) - 0.954) < 0.02
    assert abs(np.mean(z**2) - 1.0) < 0.12
    assert n_rejected <= 10  # of 4000: the 99.9 % gate turns away about 4 good estimates


def test_sigmas_weigh_the_regimes():
    """Every other estimate image-like (2.5 m): the track is barely worse than from the LiDAR ones alone,
    and much better than trusting both alike."""
    rng = np.random.default_rng(3)
    t, _, _, truth = _line(n=300)
    lidar = np.arange(300) % 2 == 0
    sigma = np.where(lidar[:, None], 0.1, 2.5) * np.ones((1, 3))
    pos = truth(t) + rng.normal(size=(300, 3)) * sigma
    query_t = np.arange(1.0, 29.0, 0.2) + 0.05
    err = {}
    for name, (tt, pp, ss) in {
        "both": (t, pos, sigma),
        "lidar_only": (t[lidar], pos[lidar], sigma[lidar]),
        "equal_weights": (t, pos, np.ones_like(sigma)),
    }.items():
        ans = smooth(tt, pp, ss, query_t)
        err[name] = np.sqrt(np.mean((ans.position - truth(query_t)) ** 2))
    assert err["both"] < 1.05 * err["lidar_only"]
    assert err["equal_weights"] > 3 * err["both"]


@pytest.mark.parametrize("motion", MOTIONS)
def test_gross_outlier_is_gated_and_does_not_move_the_track(motion):
    t, pos, sigma, _ = _line(n=100, noise=0.1)
    query_t = np.arange(0.2, 9.8, 0.1) + 0.01
    config = TrackConfig(motion=motion)
    bad = pos.copy()
    bad[50] += [15.0, -8.0, 4.0]  # a wrong detection that claims LiDAR precision
    ans = smooth(t, bad, sigma, query_t, config)
    clean = smooth(
        np.delete(t, 50), np.delete(pos, 50, axis=0), np.delete(sigma, 50, axis=0), query_t, config
    )
    assert np.flatnonzero(ans.rejected).tolist() == [50]
    assert ans.estimate_track_id[50] == -1 and (np.delete(ans.estimate_track_id, 50) == 0).all()
    np.testing.assert_allclose(ans.position, clean.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ans.sigma, clean.sigma, rtol=0, atol=1e-12)


def test_wrong_first_detection_is_discarded():
    t, pos, sigma, truth = _line(n=50, noise=0.1)
    pos[0] += [12.0, 0.0, 0.0]
    ans = smooth(t, pos, sigma, t[:5])
    assert np.flatnonzero(ans.rejected).tolist() == [0]
    assert (ans.track_id == 0).all() and ans.source[0] == "extrapolated"
    assert np.abs(ans.position - truth(t[:5])).max() < 0.3


@pytest.mark.parametrize("bias", [2.0, 8.0])
@pytest.mark.parametrize("motion", MOTIONS)
def test_good_frames_after_a_biased_noisy_run_are_not_rejected(motion, bias):
    """5 s of image-only estimates (2.5 m, biased in x) then LiDAR: no LiDAR estimate ends up rejected, the
    track follows LiDAR from its first frame (8 m: the first three are rejected, agree, and are forced in)."""
    rng = np.random.default_rng(4)
    t, _, _, truth = _line(n=150)
    image = (t > 3.0) & (t < 8.0)
    sigma = np.where(image[:, None], 2.5, 0.1) * np.ones((1, 3))
    pos = (
        truth(t)
        + rng.normal(size=(150, 3)) * np.where(image[:, None], 1.0, 0.1)
        + image[:, None] * [bias, 0, 0]
    )
    after = np.flatnonzero(t >= 8.0)
    ans = smooth(t, pos, sigma, t[after], TrackConfig(motion=motion))
    assert not ans.rejected[after].any() and not ans.rejected[t < 3.0].any()
    assert np.abs(ans.position - truth(t[after])).max() < 0.3
    assert (ans.estimate_track_id == 0).all()  # one track: the smoother joins both sides
    # answers between the last image-only and the first LiDAR estimate run continuously into both
    k = after[0]
    eps = 2e-6  # beyond FRAME_TOL_S
    ends = smooth(t, pos, sigma, [t[k - 1], t[k - 1] + eps, t[k] - eps, t[k]], TrackConfig(motion=motion))
    assert ends.source.tolist() == ["frame", "track", "track", "frame"]
    np.testing.assert_allclose(ends.position[1:3], ends.position[[0, 3]], atol=1e-3)
    # (the widened variance spreads over the link in proportion to time: steep where it was widened most)
    np.testing.assert_allclose(ends.sigma[1:3], ends.sigma[[0, 3]], atol=0.02)


@pytest.mark.parametrize("motion", MOTIONS)
def test_a_long_gap_starts_a_new_track(motion):
    t, pos, sigma, _ = _line(n=150, noise=0.1)
    keep = (t < 5.0) | (t > 10.0)
    t, pos, sigma = t[keep], pos[keep], sigma[keep]
    pos[t > 10.0] += [30.0, 0.0, 0.0]  # a jump that no gate would pass: not gated, a new track
    query_t = np.array([4.5, 5.5, 6.0, 9.0, 9.5, 10.5])
    ans = smooth(t, pos, sigma, query_t, TrackConfig(motion=motion))
    assert not ans.rejected.any()
    assert ans.estimate_track_id[t < 5].tolist() == [0] * int((t < 5).sum())
    assert (ans.estimate_track_id[t > 10] == 1).all()
    assert ans.source.tolist() == [
        "track",
        "extrapolated",
        "extrapolated",
        "extrapolated",
        "extrapolated",
        "track",
    ]
    assert ans.track_id.tolist() == [0, 0, 0, 1, 1, 1]
    np.testing.assert_allclose(
        ans.gap_s[1:5], [5.5 - t[t < 5][-1], 6.0 - t[t < 5][-1], t[t > 10][0] - 9.0, t[t > 10][0] - 9.5]
    )
    # both ends are fused: never wider than the nearer end alone, close to it near an end, and half-way
    # (7.5 s; both ends held after 1 s, with similar sigmas) well between the two held positions
    alone = smooth(t, pos, sigma, query_t, TrackConfig(motion=motion, fuse_gap_ends=False))
    assert (ans.sigma[1:5] < alone.sigma[1:5]).all()
    assert np.abs(ans.position[1:5] - alone.position[1:5]).max() < 0.5
    mid = smooth(t, pos, sigma, [7.5], TrackConfig(motion=motion)).position[0, 0]
    held = smooth(t, pos, sigma, [7.49, 7.51], TrackConfig(motion=motion, fuse_gap_ends=False)).position[:, 0]
    assert 0.3 < (mid - held[0]) / (held[1] - held[0]) < 0.7  # measured 0.47 (cv), 0.42 (ca)


@pytest.mark.parametrize("motion", MOTIONS)
def test_extrapolation_is_flagged_with_growing_sigma_and_capped(motion):
    t, pos, sigma, _ = _line(n=50, noise=0.1)
    config = TrackConfig(motion=motion, max_extrapolation_s=1.0)
    tau = np.array([0.05, 0.3, 0.9, 1.5, 3.0, 6.0])
    before = smooth(t, pos, sigma, t[0] - tau, config)
    after = smooth(t, pos, sigma, t[-1] + tau, config)
    for ans in (before, after):
        assert (ans.source == "extrapolated").all()
        np.testing.assert_allclose(ans.gap_s, tau, atol=1e-12)
        assert (np.diff(ans.sigma, axis=0) > 0).all()
        np.testing.assert_allclose(ans.position[3:], ans.position[[3, 3, 3]], atol=1e-12)  # held past 1 s
        assert np.linalg.norm(ans.position[2] - ans.position[0]) > 1.5  # it did move before the cap
    # the held position's sigma grows with speed x excess time (3 m/s in x here)
    assert after.sigma[5, 0] - after.sigma[4, 0] > 0.9 * 3.0 * 3.0


def test_sources_and_gaps_between_estimates():
    t = np.array([0.0, 0.1, 0.2, 0.3])
    pos = np.array([[0.0, 0, 10], [0.1, 0, 10], [0.2, 0, 10], [0.3, 0, 10]])
    sigma = np.full((4, 3), 0.05)
    query_t = np.array([0.1 + 5e-7, 0.15, 0.2, 0.31])
    ans = smooth(t, pos, sigma, query_t)
    assert ans.source.tolist() == ["frame", "track", "frame", "extrapolated"]
    np.testing.assert_allclose(ans.gap_s, [5e-7, 0.05, 0.0, 0.01], atol=1e-12)
    np.testing.assert_allclose(ans.position[:, 0], [0.1, 0.15, 0.2, 0.31], atol=0.02)


def test_unsorted_input_gives_the_sorted_answer():
    t, pos, sigma, _ = _line(n=60, noise=0.1)
    pos[20] += 10.0
    perm = np.random.default_rng(5).permutation(60)
    query_t = np.linspace(-1.0, 7.0, 41)
    sorted_ans = smooth(t, pos, sigma, query_t)
    shuffled = smooth(t[perm], pos[perm], sigma[perm], query_t)
    np.testing.assert_array_equal(shuffled.position, sorted_ans.position)
    np.testing.assert_array_equal(shuffled.rejected, sorted_ans.rejected[perm])
    assert shuffled.rejected[np.flatnonzero(perm == 20)[0]]


@pytest.mark.parametrize("motion", MOTIONS)
def test_estimates_at_one_time_are_fused_by_inverse_variance(motion):
    t, pos, sigma, _ = _line(n=40, noise=0.1)
    second = pos[10] + [0.05, -0.08, 0.02]
    s2 = np.array([0.2, 0.1, 0.3])
    w1, w2 = 1 / sigma[10] ** 2, 1 / s2**2
    fused_pos, fused_sigma = pos.copy(), sigma.copy()
    fused_pos[10], fused_sigma[10] = (w1 * pos[10] + w2 * second) / (w1 + w2), (w1 + w2) ** -0.5
    query_t = np.linspace(0.0, 4.0, 33)
    config = TrackConfig(motion=motion)
    two = smooth(
        np.insert(t, 11, t[10]),
        np.insert(pos, 11, second, axis=0),
        np.insert(sigma, 11, s2, axis=0),
        query_t,
        config,
    )
    one = smooth(t, fused_pos, fused_sigma, query_t, config)
    np.testing.assert_allclose(two.position, one.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(two.sigma, one.sigma, rtol=0, atol=1e-9)


def test_no_estimates_answers_none():
    ans = smooth(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.array([1.0, 2.0]))
    assert ans.source.tolist() == ["none", "none"] and np.isnan(ans.position).all()
    assert ans.track_id.tolist() == [-1, -1] and np.isinf(ans.gap_s).all() and ans.rejected.shape == (0,)


def test_one_estimate_extrapolates_with_the_initial_velocity_sigma():
    config = TrackConfig(init_velocity_sigma=2.0, max_extrapolation_s=1.0)
    ans = smooth([5.0], [[1.0, 2.0, 3.0]], [[0.1, 0.1, 0.1]], [5.0, 5.5], config)
    assert ans.source.tolist() == ["frame", "extrapolated"]
    np.testing.assert_allclose(ans.position, [[1.0, 2.0, 3.0]] * 2)
    q = config.noise_density
    np.testing.assert_allclose(ans.sigma[1], np.sqrt(0.01 + 4.0 * 0.25 + q * 0.5**3 / 3), rtol=1e-12)
