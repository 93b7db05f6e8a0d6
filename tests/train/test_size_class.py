"""The size cue: physical sizes, the size classifier (its fit, flight decision and posterior), a run's
classifier file, and the ceiling of the size alone."""

import json
import math

import numpy as np
import pytest

from prinet.data.sim.uav import DRONE_TYPES
from prinet.geometry.camera import PinholeCamera
from prinet.train.classify import per_sequence
from prinet.train.size_class import (
    SIZE_CLASSIFIER_FILE,
    SizeClassifier,
    angular_size,
    physical_size_m,
    published_size_m,
    run_size_classifier,
    size_ceiling,
    unpublished,
)

MMAUD = tuple(t.class_id for t in DRONE_TYPES.values() if t.class_id < 4)
CAMERA = PinholeCamera(600.0, 450.0, 330.0, 250.0, 640, 480)  # fx != fy, non-square


def _boxes(ids, depth_m, factor: float) -> np.ndarray:
    """Box vectors of drones of types ``ids`` at ``depth_m``, each shown ``factor`` times its published size."""
    size = factor * published_size_m(MMAUD)[np.searchsorted(MMAUD, ids)]
    w_px, h_px = CAMERA.fx * size / depth_m, CAMERA.fy * size / depth_m
    bbox = np.zeros((len(ids), 8))
    bbox[:, 4:6] = 0.5
    bbox[:, 6], bbox[:, 7] = w_px / CAMERA.width, h_px / CAMERA.height
    return bbox


def test_published_size_is_the_footprint_and_unknown_types_are_refused():
    mavic3 = DRONE_TYPES["mavic3"].size_m
    assert published_size_m((0,))[0] == pytest.approx(math.sqrt(mavic3[0] * mavic3[1]))
    with pytest.raises(
        ValueError, match=r"class ids \[7\] have no published size .* cannot be size-classified"
    ):
        published_size_m((0, 7))
    assert unpublished((0, 7, 3, 9)) == [7, 9] and unpublished(MMAUD) == []


def test_size_classifier_finds_the_type_from_box_and_depth():
    rng = np.random.default_rng(0)
    ids = rng.choice(MMAUD, 200)
    depth = rng.uniform(10.0, 40.0, 200)
    bbox = _boxes(ids, depth, factor=1.6)  # boxes hold the propellers: 1.6 x the published footprint
    sizes = physical_size_m(bbox, depth, CAMERA)
    np.testing.assert_allclose(sizes, 1.6 * published_size_m(MMAUD)[np.searchsorted(MMAUD, ids)], rtol=1e-9)
    size = SizeClassifier(MMAUD, fallback=2).fit(sizes[:100], ids[:100])
    assert size.log_scale == pytest.approx(math.log(1.6)) and size.calibrated_on == 100
    # the depth estimate within 2 %: mavic3 and phantom4 differ by 11 % in footprint, so every type is found
    estimate = depth[100:] * rng.uniform(0.98, 1.02, 100)
    np.testing.assert_array_equal(size.predict(physical_size_m(bbox[100:], estimate, CAMERA)), ids[100:])
    # uncalibrated, the propellers make every drone look a size larger: no mavic3 is recognised
    raw = SizeClassifier(MMAUD, fallback=2).predict(sizes)
    assert not (raw[ids == 0] == 0).any()
    no_depth = physical_size_m(bbox[:3], np.full(3, np.nan), CAMERA)
    np.testing.assert_array_equal(size.predict(no_depth), [2, 2, 2])
    with pytest.raises(ValueError, match=r"training class ids \[4\] are not among \[0, 1, 2, 3\]"):
        SizeClassifier(MMAUD, 0).fit(sizes[:2], np.array([4, 0]))


def test_size_ceiling_averages_frame_noise_but_not_a_flight_bias():
    """Two classes 0.06 apart in log size; each flight carries its own offset (sd 0.03, as the yaw of a flight
    does) beside frame noise (sd 0.12). Frames are near chance; a flight's mean removes the frame noise only."""
    rng = np.random.default_rng(1)
    n_flights, frames = 120, 30
    flight_ids = np.arange(n_flights) % 2
    offset = rng.normal(0.0, 0.03, n_flights)
    ids = np.repeat(flight_ids, frames)
    groups = np.repeat([f"f{i:02d}" for i in range(n_flights)], frames)
    log_size = np.repeat(0.06 * flight_ids + offset, frames) + rng.normal(0.0, 0.12, n_flights * frames)
    fit = np.repeat(np.arange(n_flights) < 80, frames)
    res = size_ceiling(log_size, ids, groups, fit, (0, 1))

    means = [log_size[fit & (ids == c)].mean() for c in (0, 1)]
    assert res["class_log_size"]["1"]["mean"] == pytest.approx(means[1])
    flight_mean = log_size.reshape(n_flights, frames).mean(axis=1)
    assert res["class_log_size"]["0"]["flight_sd"] == pytest.approx(
        flight_mean[:80][flight_ids[:80] == 0].std()
    )
    assert res["class_log_size"]["0"]["frame_sd"] == pytest.approx(math.hypot(0.12, 0.03), rel=0.1)
    threshold = sum(means) / 2
    want_frames = ((log_size[~fit] > threshold).astype(int) == ids[~fit]).sum()
    want_flights = ((flight_mean[80:] > threshold).astype(int) == flight_ids[80:]).sum()
    assert res["frame"]["correct"] == want_frames and res["frame"]["count"] == 40 * frames
    assert res["sequences"]["correct"] == want_flights and res["sequences"]["count"] == 40
    assert res["frame"]["accuracy"] < 0.7 < res["sequences"]["accuracy"] < 1.0  # the bias stays

    assert size_ceiling(log_size, ids, groups, np.ones_like(fit), (0, 1))["sequences"] is None
    with pytest.raises(ValueError, match=r"every class of \[0, 1\] needs a fitted frame"):
        size_ceiling(log_size, ids, groups, fit & (ids == 0), (0, 1))
    with pytest.raises(ValueError, match="expected finite log_size"):
        size_ceiling(np.full_like(log_size, np.nan), ids, groups, fit, (0, 1))


def test_the_size_classifier_decides_a_flight_by_its_mean_log_size():
    size = SizeClassifier(MMAUD, fallback=2)  # log_scale 0: the published sizes themselves
    mavic3, phantom4 = published_size_m((0, 3))
    # flight a: 3 frames read just under the Mavic 3 / Phantom 4 boundary, one far above: the votes say Mavic 3,
    # the mean log size Phantom 4; flight b has no depth (NaN) and takes the fallback
    edge = math.sqrt(mavic3 * phantom4)
    sizes = np.array([edge * 0.99, edge * 0.99, edge * 0.99, phantom4 * 1.04, np.nan, np.nan])
    groups = np.array(["a", "a", "a", "a", "b", "b"])
    np.testing.assert_array_equal(size.predict(sizes[:4]), [0, 0, 0, 3])
    mean = np.exp(np.log(sizes[:4]).mean())
    assert edge < mean  # the hand computation: nearer Phantom 4 in log scale
    np.testing.assert_array_equal(size.predict_sequences(sizes, groups), [3, 3, 3, 3, 2, 2])
    scored = per_sequence(np.array([3, 3, 3, 3, 0, 0]), size.predict_sequences(sizes, groups), groups, MMAUD)
    assert (scored["count"], scored["correct"], scored["mixed"]) == (2, 1, 0)


def _flights(n_flights: int, frames: int, flight_sd: float, frame_sd: float, seed: int):
    """Sizes (m) of ``n_flights`` flights of MMAUD types (each drawn 1.8 x its published size, with a log offset
    per flight and per frame), their ids and flights."""
    rng = np.random.default_rng(seed)
    flight_ids = rng.choice(MMAUD, n_flights)
    offset = rng.normal(0.0, flight_sd, n_flights)
    ids = np.repeat(flight_ids, frames)
    groups = np.repeat(np.arange(n_flights), frames)
    log_size = np.log(1.8 * published_size_m(MMAUD)[np.searchsorted(MMAUD, ids)])
    log_size += np.repeat(offset, frames) + rng.normal(0.0, frame_sd, n_flights * frames)
    return np.exp(log_size), ids, groups


def test_fit_measures_the_spread_within_and_between_flights():
    sizes, ids, groups = _flights(60, 25, flight_sd=0.03, frame_sd=0.10, seed=3)
    sizes[:5] = np.nan  # no depth: left out
    size = SizeClassifier(MMAUD, fallback=0).fit(sizes, ids, groups)
    # by hand, flight by flight
    keep = np.isfinite(sizes)
    residual = np.log(sizes[keep]) - np.log(published_size_m(MMAUD)[np.searchsorted(MMAUD, ids[keep])])
    assert size.log_scale == pytest.approx(np.median(residual)) and size.calibrated_on == keep.sum()
    residual -= size.log_scale
    means = {g: residual[groups[keep] == g].mean() for g in np.unique(groups[keep])}
    assert size.flight_sd == pytest.approx(math.sqrt(np.mean([m**2 for m in means.values()])))
    within = residual - np.array([means[g] for g in groups[keep]])
    assert size.frame_sd == pytest.approx(math.sqrt(np.mean(within**2)))
    assert 0.02 < size.flight_sd < 0.045 and 0.09 < size.frame_sd < 0.11  # the drawn spreads
    alone = SizeClassifier(MMAUD, fallback=0).fit(sizes, ids)  # no flights: each sample its own
    assert alone.frame_sd == 0.0 and alone.flight_sd == pytest.approx(math.sqrt(np.mean(residual**2)))


def test_the_posterior_is_the_nearest_size_and_grows_surer_with_frames():
    size = SizeClassifier(MMAUD, fallback=0, log_scale=0.5, frame_sd=0.1, flight_sd=0.02)
    rng = np.random.default_rng(4)
    log_size = np.log(1.65 * published_size_m(MMAUD)[rng.integers(0, 4, 50)]) + rng.normal(0, 0.05, 50)
    one = size.posterior(log_size, np.ones(50))
    np.testing.assert_allclose(one.sum(axis=1), 1.0, rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(MMAUD)[one.argmax(axis=1)], size.predict(np.exp(log_size)))
    # by hand: the log ratio of the Mavic 3's and the Phantom 4's probabilities (the nearest two types) is that
    # of their Gaussians, of variance flight^2 + frame^2 / n, at sizes between them
    between = np.log(1.65 * published_size_m((0, 3))).mean() + np.linspace(-0.05, 0.05, 11)
    d = between[:, None] - (np.log(published_size_m((0, 3))) + 0.5)[None]
    for n in (1, 4, 100):
        var = 0.02**2 + 0.1**2 / n
        p = size.posterior(between, np.full(11, n))
        np.testing.assert_allclose(np.log(p[:, 3] / p[:, 0]), -0.5 * (d[:, 1] ** 2 - d[:, 0] ** 2) / var)
    many = size.posterior(log_size, np.full(50, 100))
    assert (many.max(axis=1) >= one.max(axis=1) - 1e-12).all() and (many.max(axis=1) > one.max(axis=1)).any()
    sure = SizeClassifier(MMAUD, fallback=0).posterior(log_size, np.ones(50))  # unfitted: near certain
    assert np.isfinite(sure).all() and (sure.max(axis=1) > 0.999).all()


def test_a_run_keeps_its_size_classifier(tiny_run, tiny_cache, tmp_path):
    import shutil

    from prinet.preprocess.cache import Cache
    from prinet.train.data import part_indices
    from prinet.train.records import read_run_record

    run = shutil.copytree(tiny_run, tmp_path / "run")
    classes = (0, 1, 2, 3)
    size = run_size_classifier(run, classes)
    cache = Cache(tiny_cache)
    train = part_indices(cache, read_run_record(run).split, "train")
    assert size.calibrated_on == len(train) and size.classes == classes
    saved = json.loads((run / SIZE_CLASSIFIER_FILE).read_text())
    assert (saved["format"], saved["version"], saved["classes"]) == (
        "prinet-size-classifier",
        1,
        [0, 1, 2, 3],
    )
    assert run_size_classifier(run, classes, cache="/nowhere") == size  # read back, the cache not needed
    with pytest.raises(
        ValueError, match=r"size_classifier.json: classes \[0, 1, 2, 3\], the run's are \[0, 1\]"
    ):
        run_size_classifier(run, (0, 1))
    (run / SIZE_CLASSIFIER_FILE).write_text(json.dumps({**saved, "log_scale": "x"}))
    with pytest.raises(ValueError, match=r"size_classifier.json: not a size classifier \(ValueError"):
        run_size_classifier(run, classes)
    (run / SIZE_CLASSIFIER_FILE).unlink()
    with pytest.raises(ValueError, match=r"no size_classifier.json and its cache /nowhere is gone"):
        run_size_classifier(run, classes, cache="/nowhere")
    assert not (run / SIZE_CLASSIFIER_FILE).exists()


def test_the_angle_a_box_spans_times_its_depth_is_its_size():
    bbox = _boxes(np.array([0, 3]), np.array([12.0, 30.0]), factor=1.0)
    np.testing.assert_allclose(angular_size(bbox, CAMERA) * [12.0, 30.0], published_size_m((0, 3)), rtol=1e-9)
