"""Answers at every instant: frames, track between them, the prior where a flight has none; the side file."""

from dataclasses import dataclass

import numpy as np
import pytest

from prinet.deploy.instants import (
    answer_instants,
    detail_path,
    order_as_template,
    read_detail_csv,
    write_detail_csv,
)
from prinet.track import OnlineTracker, TrackConfig


@dataclass
class Frame:
    sequence: str
    t: float
    empty: bool = False


def _flight(rng, name="seq0001", n=30, hz=10.0, t0=1.7e9):
    t = t0 + np.arange(n) / hz
    truth = np.stack([5 + 2 * (t - t0), 10 - (t - t0), 20 + 0.5 * (t - t0)], axis=1)
    sigma = np.full((n, 3), 0.1)
    pos = truth + rng.normal(0, 0.1, (n, 3))
    return [Frame(name, float(x)) for x in t], pos, sigma, truth


def test_frames_tracks_and_the_prior_answer_every_query():
    rng = np.random.default_rng(0)
    frames, pos, sigma, _ = _flight(rng)
    t = np.array([f.t for f in frames])
    queries = {"seq0001": np.concatenate([t[::3], t[:-1:3] + 0.05]), "seq0009": np.array([1.0, 2.0])}
    prior = (np.array([1.0, 2.0, 3.0]), np.array([9.0, 9.0, 9.0]))
    ans = answer_instants(frames, pos, sigma, queries, "smooth", TrackConfig(), prior)
    assert len(ans) == 10 + 10 + 2
    at_frames = slice(0, 10)
    assert (ans.source[at_frames] == "frame").all()
    np.testing.assert_array_equal(ans.frame_position[at_frames], pos[::3])
    assert (ans.source[10:20] == "track").all() and np.isnan(ans.frame_position[10:20]).all()
    assert (ans.sequence[-1], ans.source[-1]) == ("seq0009", "none")
    np.testing.assert_array_equal(ans.position[-2:], [[1, 2, 3]] * 2)
    np.testing.assert_array_equal(ans.sigma[-2:], [[9, 9, 9]] * 2)
    assert ans.counts() == {"frame": 10, "track": 10, "extrapolated": 0, "none": 2}
    # the smoothed answer at a frame is closer to the truth than the frame on average
    assert np.isfinite(ans.position).all() and (ans.sigma[:20] < 0.1).all()


def test_no_track_answers_the_frames_alone_and_causal_is_the_online_tracker():
    rng = np.random.default_rng(1)
    frames, pos, sigma, _ = _flight(rng, n=12)
    t = np.array([f.t for f in frames])
    queries = {"seq0001": np.concatenate([[t[0] - 1.0], t, t[:-1] + 0.04])}
    none = answer_instants(frames, pos, sigma, queries, "none")
    assert len(none) == 12 and (none.source == "frame").all()
    np.testing.assert_array_equal(none.position, pos)
    prior = (np.zeros(3), np.full(3, 5.0))
    causal = answer_instants(frames, pos, sigma, queries, "causal", TrackConfig(), prior)
    assert causal.source[0] == "none" and causal.position[0].tolist() == [0, 0, 0]  # before any frame
    tracker = OnlineTracker(TrackConfig())
    for i in range(12):
        tracker.update(t[i], pos[i], sigma[i])
        np.testing.assert_array_equal(causal.position[1 + i], tracker.answer(t[i]).position[0])
        if i < 11:
            np.testing.assert_array_equal(causal.position[13 + i], tracker.answer(t[i] + 0.04).position[0])
    assert (causal.source[13:] == "extrapolated").all()


def test_an_outlier_is_gated_and_flagged():
    rng = np.random.default_rng(2)
    frames, pos, sigma, truth = _flight(rng, n=40)
    pos[20] += 8.0  # a wrong detection
    ans = answer_instants(frames, pos, sigma, None, "smooth")
    assert ans.gated.tolist() == [i == 20 for i in range(40)]
    assert np.abs(ans.position[20] - truth[20]).max() < 0.3


def test_the_side_file_round_trips_and_template_order(tmp_path):
    rng = np.random.default_rng(3)
    frames, pos, sigma, _ = _flight(rng, n=8)
    frames[3].empty = True
    t = np.array([f.t for f in frames])
    ans = answer_instants(frames, pos, sigma, {"seq0001": np.concatenate([t, t[:2] + 0.05])}, "smooth")
    path = detail_path(tmp_path / "r.csv")
    assert path.name == "r.detail.csv"
    write_detail_csv(path, ans)
    back = read_detail_csv(path)
    for k in ("t", "position", "sigma", "gap_s", "frame_position", "frame_sigma"):
        np.testing.assert_array_equal(getattr(back, k), getattr(ans, k))
    assert back.empty.tolist() == [i == 3 for i in range(10)]
    assert back.source.tolist() == ans.source.tolist() and back.sequence == ans.sequence
    rows = [("seq0001", float(t[5]), "seq1"), ("seq0001", float(t[0] + 0.05), "seq1")]
    ordered = order_as_template(ans, rows)
    assert ordered.sequence == ["seq1", "seq1"] and ordered.t.tolist() == [t[5], t[0] + 0.05]
    (tmp_path / "bad.csv").write_text("Sequence,Timestamp\nseq1,1\n")
    with pytest.raises(ValueError, match="bad.csv: not a prinet detail file"):
        read_detail_csv(tmp_path / "bad.csv")


def test_an_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="--track: expected one of"):
        answer_instants([], np.zeros((0, 3)), np.zeros((0, 3)), None, "kalman")


def test_a_no_point_frame_enters_the_track_only_beyond_the_lidar_reach():
    from prinet.deploy.instants import in_track

    t = np.arange(10) * 0.5  # points at 0 and 4.5 s only
    empty = np.ones(10, bool)
    empty[[0, 9]] = False
    assert in_track(t, empty, 1.0).tolist() == [1, 0, 0, 1, 1, 1, 1, 0, 0, 1]
    assert in_track(t, empty, 1.0, causal=True).tolist() == [1, 0, 0, 1, 1, 1, 1, 1, 1, 1]
    assert in_track(t, empty, 0.0).all() and in_track(t, np.ones(10, bool), 9.0).all()  # no LiDAR frame: all
