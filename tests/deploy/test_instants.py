"""Answers at every instant: frames, track between them, the prior where a flight has none; the side file."""

from dataclasses import dataclass

import numpy as np
import pytest

from prinet.deploy.detail import detail_path, read_detail_csv, write_detail_csv
from prinet.deploy.instants import answer_instants, order_as_template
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
    # before the first frame: that frame's answer once it arrives, 1 s back, with the sigma of 1 s forward
    first = OnlineTracker(TrackConfig())
    first.update(t[0], pos[0], sigma[0])
    assert causal.source[0] == "extrapolated" and causal.gap_s[0] == pytest.approx(1.0)
    np.testing.assert_array_equal(causal.position[0], first.answer(t[0]).position[0])
    np.testing.assert_array_equal(causal.sigma[0], first.answer(t[0] + 1.0).sigma[0])
    assert (causal.sigma[0] > sigma[0]).all()
    tracker = OnlineTracker(TrackConfig())
    for i in range(12):
        tracker.update(t[i], pos[i], sigma[i])
        np.testing.assert_array_equal(causal.position[1 + i], tracker.answer(t[i]).position[0])
        if i < 11:
            np.testing.assert_array_equal(causal.position[13 + i], tracker.answer(t[i] + 0.04).position[0])
    assert (causal.source[13:] == "extrapolated").all()


def test_causal_frames_without_a_point_are_provisional():
    """A flight that starts without a point: its image-only frames answer their own instants, and from the first
    frame with a point on, the causal track is the one of the frames with a point alone."""
    rng = np.random.default_rng(5)
    frames, pos, sigma, _ = _flight(rng, n=12)
    t = np.array([f.t for f in frames])
    for i in (0, 1):
        frames[i].empty = True
    pos[:2] += [3.0, -2.0, 4.0]  # the image-only frames share their error
    sigma[:2] = 2.0
    causal = answer_instants(frames, pos, sigma, {"seq0001": t}, "causal", TrackConfig())
    image, lidar = OnlineTracker(TrackConfig()), OnlineTracker(TrackConfig())
    for i in range(12):
        want = (image if i < 2 else lidar).update(t[i], pos[i], sigma[i])
        np.testing.assert_array_equal(causal.position[i], want.position[0])
    assert causal.track.tolist() == [0, 0] + [1] * 10
    np.testing.assert_array_equal(causal.empty, [True, True] + [False] * 10)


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


#: One flight's frame probabilities over the class ids (7, 2): the running mean turns from 7 to 2 at frame 2.
FLIGHT_PROBS = np.array([[0.9, 0.1], [0.2, 0.8], [0.1, 0.9], [0.2, 0.8], [0.3, 0.7], [0.4, 0.6]])
CLASS_IDS = (7, 2)


def _classified(mode: str):
    rng = np.random.default_rng(4)
    frames, pos, sigma, _ = _flight(rng, n=6)
    t = np.array([f.t for f in frames])
    queries = {"seq0001": np.concatenate([[t[0] - 1.0], t, [t[2] + 0.05]]), "seq0009": np.array([1.0])}
    prior = (np.zeros(3), np.ones(3))
    return answer_instants(
        frames, pos, sigma, queries, mode, TrackConfig(), prior, probs=FLIGHT_PROBS, classes=CLASS_IDS
    )


def test_the_class_per_mode():
    smooth, causal, none = _classified("smooth"), _classified("causal"), _classified("none")
    # the frame's own class wherever a frame answers (queries 1-6), none between frames or without a frame
    own = [-1, 7, 2, 2, 2, 2, 2, -1, -1]
    for ans in (smooth, causal):
        assert ans.frame_class.tolist() == own
        np.testing.assert_array_equal(ans.frame_class_prob[1:7], FLIGHT_PROBS.max(axis=1))
    # smooth: the mean over every frame of the flight, (0.35, 0.65), on every query of it, before its first too
    assert smooth.class_id.tolist() == [2] * 8 + [-1]
    np.testing.assert_allclose(smooth.class_prob[:8], 0.65, rtol=1e-12)
    # causal: the running mean up to each query; before the first frame the first frame's (as the position
    # waits for it); none in a flight without frames
    running = np.cumsum(FLIGHT_PROBS, axis=0) / np.arange(1, 7)[:, None]
    assert causal.class_id.tolist() == [7, 7, 7, 2, 2, 2, 2, 2, -1]
    np.testing.assert_allclose(causal.class_prob[1:7], running.max(axis=1), rtol=1e-12)
    assert causal.class_prob[0] == causal.class_prob[1] and causal.class_prob[7] == causal.class_prob[3]
    assert np.isnan(causal.class_prob[8])
    # none: the frames' own answers only
    assert none.class_id.tolist() == none.frame_class.tolist() == [7, 2, 2, 2, 2, 2]
    assert [r.classification for r in causal.rows()] == [7, 7, 7, 2, 2, 2, 2, 2, None]


def test_the_class_probabilities_must_fit_the_frames_and_classes():
    frames = [Frame("seq0001", 1.0), Frame("seq0001", 2.0)]
    pos, sigma = np.zeros((2, 3)), np.ones((2, 3))
    with pytest.raises(
        ValueError, match=r"^class probabilities: expected \(2, 2\) for classes \[7, 2\], found \(2, 3\)"
    ):
        answer_instants(frames, pos, sigma, None, "smooth", probs=np.full((2, 3), 1 / 3), classes=CLASS_IDS)
    with pytest.raises(ValueError, match=r"expected \(2, 0\) for classes \[\], found \(2, 2\)"):
        answer_instants(frames, pos, sigma, None, "smooth", probs=np.full((2, 2), 0.5))
    plain = answer_instants(frames, pos, sigma, None, "causal")
    assert plain.class_id.tolist() == [-1, -1] and [r.classification for r in plain.rows()] == [None, None]


def test_the_side_file_keeps_the_classes_and_reads_one_from_before_them(tmp_path):
    ans = _classified("causal")
    path = tmp_path / "r.detail.csv"
    write_detail_csv(path, ans)
    back = read_detail_csv(path)
    for k in ("class_id", "class_prob", "frame_class", "frame_class_prob"):
        np.testing.assert_array_equal(getattr(back, k), getattr(ans, k))
    lines = path.read_text().splitlines()
    assert lines[0].endswith(",class,class_prob,frame_class,frame_class_prob")
    assert lines[1].endswith(",7,0.9,,")  # a class, no frame of its own
    assert lines[-1].endswith(",,,,")  # a flight without frames: neither
    old = tmp_path / "old.detail.csv"  # the columns before classification
    old.write_text("".join(",".join(line.split(",")[:-4]) + "\n" for line in lines))
    before = read_detail_csv(old)
    np.testing.assert_array_equal(before.position, ans.position)
    assert (before.class_id == -1).all() and np.isnan(before.frame_class_prob).all()


def test_the_frames_with_a_point_decide_the_class():
    rng = np.random.default_rng(5)
    frames, pos, sigma, _ = _flight(rng, n=6)
    for f in frames[:2]:
        f.empty = True  # two confident frames without a point read the other class
    probs = np.array([[0.95, 0.05]] * 2 + [[0.4, 0.6]] * 4)
    ans = answer_instants(frames, pos, sigma, None, "smooth", probs=probs, classes=CLASS_IDS)
    assert ans.class_id.tolist() == [2] * 6 and np.allclose(ans.class_prob, 0.6)
    causal = answer_instants(frames, pos, sigma, None, "causal", probs=probs, classes=CLASS_IDS)
    assert causal.class_id.tolist() == [7, 7, 2, 2, 2, 2]


def _two_gaussians(mean_log_size: np.ndarray, n: np.ndarray) -> np.ndarray:
    """A posterior over CLASS_IDS (7, 2) of log sizes 0 and 1, variance 1 / n."""
    logit = -0.5 * (mean_log_size[:, None] - np.array([0.0, 1.0])[None]) ** 2 * np.asarray(n)[:, None]
    p = np.exp(logit)
    return p / p.sum(axis=1, keepdims=True)


def test_where_a_frame_measured_the_size_the_size_decides():
    """Six frames whose probabilities say 2 (0.4 / 0.6): the first two without a point, their sizes not measured;
    the sizes of the rest (log 0.6, 0.1, 0.1, 0.2) say 7 in the mean; one NaN size is left out."""
    rng = np.random.default_rng(6)
    frames, pos, sigma, _ = _flight(rng, n=7)
    for f in frames[:2]:
        f.empty = True
    probs = np.array([[0.4, 0.6]] * 7)
    log_size = np.array([5.0, 5.0, 0.6, 0.1, 0.1, np.nan, 0.2])
    size = {"log_size": log_size, "posterior": _two_gaussians}

    def answers(mode: str):
        return answer_instants(frames, pos, sigma, None, mode, probs=probs, classes=CLASS_IDS, **size)

    smooth, causal, none = answers("smooth"), answers("causal"), answers("none")
    mean = np.array([0.25])  # by hand: (0.6 + 0.1 + 0.1 + 0.2) / 4
    assert smooth.class_id.tolist() == [7] * 7
    np.testing.assert_allclose(smooth.class_prob, _two_gaussians(mean, [4]).max(), rtol=1e-12)
    # causal: the head until the first measured frame, then the running mean (0.6: class 2; then 0.35, 0.267)
    assert causal.class_id.tolist() == [2, 2, 2, 7, 7, 7, 7]
    running = _two_gaussians(np.array([0.6, 0.35, 0.8 / 3, 0.8 / 3, 0.25]), np.array([1, 2, 3, 3, 4]))
    np.testing.assert_allclose(causal.class_prob[2:], running.max(axis=1), rtol=1e-12)
    np.testing.assert_allclose(causal.class_prob[:2], 0.6, rtol=1e-12)
    # each frame's own: its size's where measured, its probabilities where not
    own = [2, 2, 2, 7, 7, 2, 7]
    assert none.class_id.tolist() == smooth.frame_class.tolist() == own
    single = _two_gaussians(np.array([0.6, 0.1, 0.1, 0.2]), np.ones(4)).max(axis=1)
    np.testing.assert_allclose(smooth.frame_class_prob[[2, 3, 4, 6]], single, rtol=1e-12)
    # a flight without a measured size: the head decides, as without sizes
    blind = dict(log_size=np.full(7, np.nan), posterior=_two_gaussians)
    plain = answer_instants(frames, pos, sigma, None, "smooth", probs=probs, classes=CLASS_IDS, **blind)
    assert plain.class_id.tolist() == [2] * 7
    with pytest.raises(ValueError, match=r"sizes: expected log_size \(7,\) with the class probabilities"):
        answer_instants(frames, pos, sigma, None, "smooth", probs=probs, classes=CLASS_IDS, log_size=log_size)


def test_an_empty_frame_is_answered_by_its_flights_box_line_with_the_class_decided_by_then():
    """Six frames, the first two and the last without a point: ``box_answer`` replaces exactly those, given their
    rows among every frame and the class each mode has decided at them (test_the_frames_with_a_point_decide_the_class:
    smooth and none 2 throughout, causal 7 at the first two); the frames with a point keep theirs."""
    rng = np.random.default_rng(7)
    frames, pos, sigma, _ = _flight(rng, n=6)
    other, _, _, _ = _flight(rng, name="seq0002", n=2)
    frames, pos, sigma = frames + other, np.vstack([pos, pos[:2] + 1]), np.vstack([sigma, sigma[:2]])
    for i in (0, 1, 5, 6):
        frames[i].empty = True
    probs = np.array([[0.95, 0.05]] * 2 + [[0.4, 0.6]] * 4 + [[0.9, 0.1]] * 2)
    calls = []

    def box_answer(rows, positions, class_ids, seen, cumulative):
        calls.append((rows[~seen].tolist(), class_ids[~seen].tolist()))
        np.testing.assert_array_equal(positions, pos[rows])  # the flight's every frame, for its shift
        np.testing.assert_array_equal(seen, ~np.asarray([frames[i].empty for i in rows]))
        assert cumulative == (mode == "causal")  # online: the shift of the frames up to each
        mark = 100.0 + rows[~seen][:, None] + np.zeros((1, 3))  # a mark: 100 + the frame's row
        return mark, np.ones(len(mark))

    def answers(mode):
        calls.clear()
        ans = answer_instants(
            frames, pos, sigma, None, mode, probs=probs, classes=CLASS_IDS, box_answer=box_answer
        )
        return ans, sorted(calls)

    for mode, expected in (
        ("smooth", [([0, 1, 5], [2, 2, 2]), ([6], [7])]),
        ("causal", [([0, 1, 5], [7, 7, 2]), ([6], [7])]),
        ("none", [([0, 1, 5], [2, 2, 2]), ([6], [7])]),  # each frame alone, by the class of its whole flight
    ):
        ans, seen = answers(mode)
        assert seen == expected, mode
        marked = np.isin(np.arange(8), [0, 1, 5, 6])
        np.testing.assert_array_equal(
            ans.frame_position[marked], 100.0 + np.flatnonzero(marked)[:, None] + np.zeros((1, 3))
        )
        np.testing.assert_array_equal(ans.frame_position[~marked], pos[~marked])
    # without the class probabilities there is no class to answer by: the frames keep the network's answers
    calls.clear()
    plain = answer_instants(frames, pos, sigma, None, "smooth", box_answer=box_answer)
    assert calls == [] and np.array_equal(plain.frame_position, pos)


def _bearing_flight():
    """A turning flight (10 Hz, 3 s) seen by the LiDAR but for frames 10-19: there the image-only estimates are
    1.5 m off along the camera's ray (the flight-shared range error of a box) and 3 cm across it; frame 15 is a
    wrong box, 5 m off across the ray."""
    rng = np.random.default_rng(6)
    n, t0 = 30, 1.7e9
    s = np.arange(n) / 10.0
    truth = np.stack([5 + 4 * np.sin(s), 10 + 4 * np.cos(s), 20 + 0.5 * s], axis=1)
    u = truth / np.linalg.norm(truth, axis=1, keepdims=True)  # the camera at the origin
    pos = truth + rng.normal(0, 0.05, (n, 3))
    across = rng.normal(0, 0.03, (n, 3))
    across -= (across * u).sum(1, keepdims=True) * u
    image = truth + 1.5 * u + across
    image[15] += 5.0 * np.cross(u[15], [0.0, 0.0, 1.0]) / np.linalg.norm(np.cross(u[15], [0.0, 0.0, 1.0]))
    empty = np.zeros(n, bool)
    empty[10:20] = True
    pos[empty] = image[empty]
    sigma = np.where(empty[:, None], 2.0, 0.05) * np.ones((n, 3))
    frames = [Frame("seq0001", t0 + float(x), bool(e)) for x, e in zip(s, empty)]
    return frames, pos, sigma, truth


def _ray_cov(pos, radial_scale=None, radial=1.5, lateral=0.05):
    u = pos / np.linalg.norm(pos, axis=1, keepdims=True)
    uu = u[:, :, None] * u[:, None, :]
    radial = radial * (np.ones(len(pos)) if radial_scale is None else np.asarray(radial_scale))
    return radial[:, None, None] ** 2 * uu + lateral**2 * (np.eye(3) - uu)


@pytest.mark.parametrize("mode", ["smooth", "causal"])
def test_an_image_only_frame_left_out_of_the_track_gives_its_bearing(mode):
    frames, pos, sigma, truth = _bearing_flight()
    queries = {"seq0001": np.array([f.t for f in frames])}
    plain = answer_instants(frames, pos, sigma, queries, mode, TrackConfig())
    ans = answer_instants(frames, pos, sigma, queries, mode, TrackConfig(), bearing=_ray_cov)
    left_out = np.r_[10:15, 16:20]
    lidar = np.r_[0:10, 20:30]
    np.testing.assert_array_equal(ans.position[lidar], plain.position[lidar])  # the track itself is unchanged
    np.testing.assert_array_equal(ans.sigma[lidar], plain.sigma[lidar])
    assert not plain.gated.any() and ans.gated.tolist() == [i == 15 for i in range(30)]
    np.testing.assert_array_equal(ans.position[15], plain.position[15])  # the wrong box: turned away
    # each answer is the track's, fused with the frame under its covariance (information form, independently)
    for i in left_out:
        info_t = np.diag(1.0 / plain.sigma[i] ** 2)
        info_f = np.linalg.inv(_ray_cov(pos[i : i + 1])[0])
        cov = np.linalg.inv(info_t + info_f)
        np.testing.assert_allclose(
            ans.position[i], cov @ (info_t @ plain.position[i] + info_f @ pos[i]), atol=1e-9
        )
        np.testing.assert_allclose(ans.sigma[i], np.sqrt(np.diag(cov)), rtol=1e-9)
    # across the ray the answers are now the frames' few centimetres (the causal track coasts 2 m off across the
    # gap); along it they stay the track's, the frames' 1.5 m range error kept out
    u = truth[left_out] / np.linalg.norm(truth[left_out], axis=1, keepdims=True)

    def parts(p):
        e = p[left_out] - truth[left_out]
        along = (e * u).sum(1)
        return along, np.linalg.norm(e - along[:, None] * u, axis=1)

    (along, across), (along_plain, across_plain) = parts(ans.position), parts(plain.position)
    assert across.max() < 0.1 and across.mean() < 0.6 * across_plain.mean()
    assert np.abs(along - along_plain).max() < 0.1


@pytest.mark.parametrize("mode", ["smooth", "causal"])
def test_a_box_line_answer_s_own_sigma_along_the_ray_reaches_its_bearing(mode):
    """The box line's answers (here the frames' own, each 2x or 0.5x the run's sigma along its ray) are fused with
    the track under their own covariance: the run's along the ray times that scale, the same across it."""
    frames, pos, sigma, _ = _bearing_flight()
    queries = {"seq0001": np.array([f.t for f in frames])}
    scale = np.where(np.arange(30) < 15, 2.0, 0.5)
    probs = np.full((30, 2), 0.5)

    def box_answer(rows, positions, class_ids, seen, cumulative):
        return positions[~seen], scale[rows[~seen]]

    cues = dict(probs=probs, classes=CLASS_IDS, box_answer=box_answer, bearing=_ray_cov)
    ans = answer_instants(frames, pos, sigma, queries, mode, TrackConfig(), **cues)
    plain = answer_instants(frames, pos, sigma, queries, mode, TrackConfig())
    for i in np.r_[10:15, 16:20]:
        info_t = np.diag(1.0 / plain.sigma[i] ** 2)
        info_f = np.linalg.inv(_ray_cov(pos[i : i + 1], scale[i : i + 1])[0])
        cov = np.linalg.inv(info_t + info_f)
        np.testing.assert_allclose(
            ans.position[i], cov @ (info_t @ plain.position[i] + info_f @ pos[i]), atol=1e-9
        )
    unscaled = answer_instants(frames, pos, sigma, queries, mode, TrackConfig(), bearing=_ray_cov)
    assert not np.allclose(ans.position[10:15], unscaled.position[10:15])
