"""OnlineTracker: causal answers equal to the forward pass of the offline tracker; misuse errors."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from prinet.track import OnlineTracker, TrackConfig, filter_forward, smooth
from tests.track.flights import messy_stream

MOTIONS = ["cv", "ca"]


def _drive(tracker: OnlineTracker, t, pos, sigma, query_t):
    """Updates in time order, each query answered after the estimates at or before it."""
    answers, decisions = [], []
    k = 0
    for tq in query_t:
        while k < t.size and t[k] <= tq:
            decisions.append(tracker.update(t[k], pos[k], sigma[k]))
            k += 1
        answers.append(tracker.answer(tq))
    return answers, decisions


@pytest.mark.parametrize("motion", MOTIONS)
def test_online_answers_equal_the_forward_pass(motion):
    t, pos, sigma, query_t = messy_stream(np.random.default_rng(7))
    config = TrackConfig(motion=motion)
    offline = filter_forward(t, pos, sigma, query_t, config)
    answers, decisions = _drive(OnlineTracker(config), t, pos, sigma, query_t)
    position = np.concatenate([a.position for a in answers])
    sigma_on = np.concatenate([a.sigma for a in answers])
    np.testing.assert_allclose(position, offline.position, rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(sigma_on, offline.sigma, rtol=0, atol=1e-12, equal_nan=True)
    assert np.concatenate([a.source for a in answers]).tolist() == offline.source.tolist()
    assert np.concatenate([a.track_id for a in answers]).tolist() == offline.track_id.tolist()
    np.testing.assert_allclose(np.concatenate([a.gap_s for a in answers]), offline.gap_s)
    # the stream exercised what it should: a query before any estimate, frames, outliers, a gap
    assert offline.source[0] == "none" and {"frame", "extrapolated"} <= set(offline.source.tolist())
    assert offline.track_id.max() == 1
    # decisions as made then: the wrong first detection was accepted (it started the track) and only later
    # discarded; estimates turned away and then taken back by a re-initialisation come in runs of
    # reinit_after - 1 = 2, just before the estimate that triggered it; every other decision stands
    online_rejected = np.array([d.rejected[0] for d in decisions])
    differ = np.flatnonzero(online_rejected != offline.rejected)
    assert differ[0] == 0 and not online_rejected[0] and offline.rejected[0]
    taken_back = differ[1:]
    assert taken_back.size >= 2 and online_rejected[taken_back].all()
    runs = np.split(taken_back, np.flatnonzero(np.diff(taken_back) > 1) + 1)
    assert all(len(run) == 2 and not online_rejected[run[-1] + 1] for run in runs)
    assert offline.rejected[[20, 90, 150]].all()


@pytest.mark.parametrize("motion", MOTIONS)
def test_forward_pass_is_causal_and_differs_from_the_smoother(motion):
    t, pos, sigma, query_t = messy_stream(np.random.default_rng(8))
    config = TrackConfig(motion=motion)
    full = filter_forward(t, pos, sigma, query_t, config)
    cut = query_t[40]
    keep = t <= cut
    head = filter_forward(t[keep], pos[keep], sigma[keep], query_t[:41], config)
    np.testing.assert_array_equal(head.position, full.position[:41])
    smoothed = smooth(t, pos, sigma, query_t, config)
    inside = smoothed.source == "track"
    assert np.abs(smoothed.position[inside] - full.position[inside]).max() > 0.01


def test_update_returns_the_filtered_state_and_the_gate_decision():
    tracker = OnlineTracker()
    first = tracker.update(0.0, [1.0, 2.0, 3.0], [0.1, 0.1, 0.1])
    assert first.source.tolist() == ["frame"] and not first.rejected[0]
    np.testing.assert_allclose(first.position, [[1.0, 2.0, 3.0]])
    np.testing.assert_allclose(first.sigma, [[0.1, 0.1, 0.1]])
    tracker.update(0.1, [1.0, 2.0, 3.0], [0.1, 0.1, 0.1])
    wrong = tracker.update(0.2, [9.0, 2.0, 3.0], [0.1, 0.1, 0.1])
    assert wrong.rejected[0] and wrong.source[0] == "extrapolated" and wrong.estimate_track_id[0] == -1
    assert abs(wrong.position[0, 0] - 1.0) < 0.05 and wrong.gap_s[0] == pytest.approx(0.1)
    ahead = tracker.answer([0.1, 0.5, 3.0])
    assert ahead.source.tolist() == ["frame", "extrapolated", "extrapolated"]
    assert (np.diff(ahead.sigma[:, 0]) > 0).all()


def test_provisional_estimates_answer_but_never_enter_the_state_the_plain_ones_update():
    rng = np.random.default_rng(11)
    t = np.arange(30) * 0.1
    truth = np.stack([2.0 * t, 10.0 - t, 20.0 + 0.5 * t], axis=1)
    pos, sigma = truth + rng.normal(0.0, 0.1, (30, 3)), np.full((30, 3), 0.1)
    image = np.zeros(30, bool)
    image[10:14] = True  # an image-only stretch, 2 m off on x with a sigma of 1 m: it shares its error
    pos[image, 0] += 2.0
    sigma[image] = 1.0
    mixed, plain, forked = OnlineTracker(), OnlineTracker(), None
    for k in range(30):
        got = mixed.update(t[k], pos[k], sigma[k], provisional=image[k])
        if image[k]:  # while they last: a copy of the plain state, given the provisional estimates since it
            forked = copy.deepcopy(plain) if forked is None else forked
            want, now = forked.update(t[k], pos[k], sigma[k]), forked.answer(t[k] + 0.05)
        else:
            forked = None
            want, now = plain.update(t[k], pos[k], sigma[k]), plain.answer(t[k] + 0.05)
        np.testing.assert_array_equal(got.position, want.position)
        np.testing.assert_array_equal(got.sigma, want.sigma)
        np.testing.assert_array_equal(mixed.answer(t[k] + 0.05).position, now.position)
        assert got.track_id.tolist() == want.track_id.tolist() == [0]
    # the plain state coasted over the stretch: fed as plain estimates, the stretch pulls it (the control)
    control = OnlineTracker()
    for k in range(30):
        control.update(t[k], pos[k], sigma[k])
    assert not np.array_equal(control.answer(t[-1]).position, mixed.answer(t[-1]).position)


def test_a_track_started_by_provisional_estimates_yields_to_the_first_plain_one():
    tracker = OnlineTracker()
    first = tracker.update(0.0, [3.0, 0.0, 20.0], [1.0, 1.0, 1.0], provisional=True)
    assert first.track_id.tolist() == [0] and not first.rejected[0]
    tracker.update(0.1, [3.2, 0.0, 20.0], [1.0, 1.0, 1.0], provisional=True)
    lidar = tracker.update(0.2, [0.0, 0.0, 20.0], [0.1, 0.1, 0.1])
    # a new track at the LiDAR estimate (velocity from the prior alone, not from 3 m in 0.1 s), a new id
    np.testing.assert_allclose(lidar.position, [[0.0, 0.0, 20.0]])
    assert lidar.track_id.tolist() == [1]
    fresh = OnlineTracker()
    fresh.update(0.2, [0.0, 0.0, 20.0], [0.1, 0.1, 0.1])
    np.testing.assert_array_equal(tracker.answer(0.7).position, fresh.answer(0.7).position)


def test_online_misuse_errors():
    tracker = OnlineTracker()
    assert tracker.answer(1.0).source.tolist() == ["none"]
    tracker.update(1.0, [0.0, 0.0, 10.0], [0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match=r"OnlineTracker.update: t: expected >= the previous estimate's 1.0"):
        tracker.update(0.5, [0.0, 0.0, 10.0], [0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match=r"OnlineTracker.answer: t: expected >= the latest accepted"):
        tracker.answer(0.9)
    with pytest.raises(ValueError, match=r"OnlineTracker.update: pos: expected shape \(3,\), found \(1, 3\)"):
        tracker.update(2.0, [[0.0, 0.0, 10.0]], [0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match=r"OnlineTracker.update: sigma: expected > 0"):
        tracker.update(2.0, [0.0, 0.0, 10.0], [0.1, 0.0, 0.1])
    with pytest.raises(ValueError, match=r"OnlineTracker.update: t: expected finite times"):
        tracker.update(float("nan"), [0.0, 0.0, 10.0], [0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match=r"OnlineTracker.update: t: expected a scalar, found shape \(2,\)"):
        tracker.update([2.0, 3.0], [0.0, 0.0, 10.0], [0.1, 0.1, 0.1])
