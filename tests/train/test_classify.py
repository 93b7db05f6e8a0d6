"""Class metrics, the track decision per sequence, the class baselines, and evaluation's classification entry."""

import json
import math
import shutil

import numpy as np
import pytest

from prinet.cli import main
from prinet.config import to_dict
from prinet.data.sim.uav import DRONE_TYPES
from prinet.geometry.camera import PinholeCamera
from prinet.preprocess.cache import Cache
from prinet.preprocess.dataset import NoiseConfig
from prinet.train import evaluate_run
from prinet.train.checkpoint import load_model
from prinet.train.classify import (
    SizeClassifier,
    class_metrics,
    majority_class,
    per_sequence,
    physical_size_m,
    published_size_m,
    sequence_metrics,
    size_ceiling,
)
from prinet.train.data import part_indices
from prinet.train.evaluate import predict_outputs
from prinet.train.records import EvalResult, read_eval, read_run_record, write_eval


def test_class_metrics_match_a_hand_count():
    true = [0, 0, 1, 1, 3, -1, 3]
    pred = [0, 1, 1, 1, 0, 2, -1]  # the unlabelled sample's 2 is ignored; the last answer names no class
    range_m = [5.0, 15.0, 25.0, 5.0, 15.0, 99.0, 25.0]
    m = class_metrics(true, pred, (0, 1, 3), range_m, (0.0, 10.0, 20.0, 30.0, math.inf))
    assert (m["count"], m["unlabelled"], m["correct"], m["accuracy"]) == (6, 1, 3, 0.5)
    assert m["classes"] == [0, 1, 3]
    assert m["confusion"] == [[1, 1, 0], [0, 2, 0], [1, 0, 0]] and m["no_class"] == [0, 0, 1]
    assert m["per_class"]["0"] == {
        "name": "mavic3",
        "support": 2,
        "predicted": 2,
        "precision": 0.5,
        "recall": 0.5,
    }
    assert m["per_class"]["1"]["precision"] == pytest.approx(2 / 3) and m["per_class"]["1"]["recall"] == 1.0
    assert m["per_class"]["3"] == {
        "name": "phantom4",
        "support": 2,
        "predicted": 0,
        "precision": None,
        "recall": 0.0,
    }
    bins = m["range_bins"]
    assert [(b["lo_m"], b["hi_m"], b["count"], b["accuracy"]) for b in bins] == [
        (0.0, 10.0, 2, 1.0),
        (10.0, 20.0, 2, 0.0),
        (20.0, 30.0, 2, 0.5),
        (30.0, None, 0, None),  # the unlabelled sample at 99 m is not counted
    ]
    assert "range_bins" not in class_metrics(true, pred, (0, 1, 3))


def test_class_metrics_refuse_bad_input():
    with pytest.raises(ValueError, match=r"true class ids \[9\] are not among the classes \[0, 1\]"):
        class_metrics([0, 9], [0, 0], (0, 1))
    with pytest.raises(ValueError, match="2 predictions for 3 samples"):
        class_metrics([0, 1, 1], [0, 1], (0, 1))
    with pytest.raises(ValueError, match="expected pred_ids of shape \\(N,\\) integer, found float64"):
        class_metrics([0, 1], [0.0, 1.0], (0, 1))
    with pytest.raises(ValueError, match="expected distinct class ids >= 0, found \\[1, 1\\]"):
        class_metrics([1], [1], (1, 1))
    with pytest.raises(ValueError, match="at least 2 increasing edges"):
        class_metrics([1], [1], (1,), [3.0], (10.0, 0.0))


def test_sequence_metrics_score_frames_tracks_and_sequences():
    # A (true 0): p0 0.4 0.9 0.4 0.9 -> frames 2 right, mean 0.65 -> offline 0 (4 right), online 1,0,0,0 (3 right)
    # B (true 1): p0 0.8 0.3 0.3 -> frames 2 right, mean 0.47 -> offline 1 (3 right), online 0,0,1 (1 right)
    # C (true 1, 1, 0: mixed, its class 1): p0 0.9 everywhere -> class 0 everywhere: 1 right, sequence wrong
    groups = np.array(
        ["A", "B", "A", "B", "A", "B", "A", "C", "C", "C"], object
    )  # interleaved, time order kept
    p0 = np.array([0.4, 0.8, 0.9, 0.3, 0.4, 0.3, 0.9, 0.9, 0.9, 0.9])
    true = np.array([0, 1, 0, 1, 0, 1, 0, 1, 1, 0])
    probs = np.stack([p0, 1 - p0], axis=1)
    m = sequence_metrics(true, probs, groups, (0, 1))
    assert m["frame"]["correct"] == 2 + 2 + 1
    assert m["track_offline"]["correct"] == 4 + 3 + 1
    assert m["track_online"]["correct"] == 3 + 1 + 1
    seq = m["sequences"]
    assert (seq["count"], seq["correct"], seq["mixed"]) == (3, 2, 1)
    assert seq["confusion"] == [[1, 0], [1, 1]]  # A right, B right, C (class 1) decided 0
    ranged = sequence_metrics(true, probs, groups, (0, 1), np.full(10, 5.0), (0.0, 10.0))
    assert ranged["frame"]["range_bins"][0]["accuracy"] == 0.5 and "range_bins" not in ranged["sequences"]
    with pytest.raises(ValueError, match=r"expected probs of shape \(10, 3\), found \(10, 2\)"):
        sequence_metrics(true, probs, groups, (0, 1, 2))


def test_majority_class_leaves_out_unknown_ids():
    np.testing.assert_array_equal(majority_class([2, 2, 1, -1, -1, -1, 0], 3), [2, 2, 2])
    np.testing.assert_array_equal(majority_class([1, 0], 2), [0, 0])  # a tie: the smallest id
    with pytest.raises(ValueError, match="no training sample carries a class id"):
        majority_class([-1, -1], 2)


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


def test_an_eval_json_without_classification_still_loads(tmp_path):
    metrics = {"rmse_m": {"x": 1.0, "y": 2.0, "z": 3.0}, "rmse_mean_m": 2.0, "count": 4}
    result = EvalResult("run", "prinet", "best.ckpt", "cache", None, "test", ("s1",), NoiseConfig(), metrics,
                        metrics, 1.0, classification={"classes": [0, 1]})  # fmt: skip
    path = tmp_path / "eval.json"
    write_eval(path, result)
    assert read_eval(path) == result
    data = to_dict(result)
    del data["classification"]
    path.write_text(json.dumps(data))
    assert read_eval(path).classification is None


def test_evaluate_carries_classification_and_the_confusion_png(tiny_run, tiny_cache, tmp_path, capsys):
    out = tmp_path / "test.json"
    assert main(["evaluate", "--run", str(tiny_run), "--out", str(out), "--no-progress"]) == 0
    assert "class accuracy" in capsys.readouterr().out
    assert (tmp_path / "test_confusion.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    c = read_eval(out).classification
    # recompute the per-frame decision and the majority baseline from the model and the cache
    record, cache = read_run_record(tiny_run), Cache(tiny_cache)
    idx = part_indices(cache, record.split, "test")
    _, probs = predict_outputs(load_model(tiny_run / "best.ckpt"), cache, idx)
    classes = np.asarray(record.model.config.classes)
    true = cache.column("class_id")[idx]
    assert c["classes"] == list(classes) == [0, 1, 2, 3]
    assert c["frame"]["count"] == len(idx) and c["frame"]["correct"] == int(
        (classes[probs.argmax(1)] == true).sum()
    )
    train_ids = cache.column("class_id")[part_indices(cache, record.split, "train")]
    majority = np.bincount(train_ids).argmax()
    assert c["baselines"]["majority"]["correct"] == int((true == majority).sum())
    assert c["sequences"]["count"] == len(record.split.test)
    size = c["baselines"]["size"]
    assert size["count"] == len(idx) and size["no_depth"] == 0  # every synthetic view holds its 40 points
    assert size["params"]["calibrated_on"] == len(train_ids)
    assert size["sequences"]["count"] == len(record.split.test)
    assert size["track_offline"]["count"] == len(idx)


def test_without_any_lidar_point_the_size_classifier_answers_the_majority(tiny_run):
    result = evaluate_run(tiny_run, noise=NoiseConfig(mask_ratio=1.0))
    c = result.classification
    size, majority = c["baselines"]["size"], c["baselines"]["majority"]
    assert size["no_depth"] == result.metrics["count"]
    assert size["confusion"] == majority["confusion"]
    assert size["track_offline"]["confusion"] == majority["confusion"]  # no flight has a size: the fallback


def test_a_cache_with_classes_the_run_does_not_know_is_refused(tiny_run, tiny_cache, tmp_path):
    cache = shutil.copytree(tiny_cache, tmp_path / "cache")
    shard = next((cache / "shards").iterdir())
    ids = np.load(shard / "class_id.npy")
    ids[0] = 5
    np.save(shard / "class_id.npy", ids)
    with pytest.raises(ValueError, match=r"class ids \[5\] that run .* does not know"):
        evaluate_run(tiny_run, cache)


def test_frames_with_a_point_outvote_those_without():
    from prinet.track.classes import offline, online

    # one flight: two confident wrong frames without a point, then three right ones with a point (p0 0.4)
    p0 = np.array([0.95, 0.95, 0.4, 0.4, 0.4])
    probs, groups = np.stack([p0, 1 - p0], axis=1), np.zeros(5, np.int64)
    trusted = np.array([False, False, True, True, True])
    assert offline(probs, groups)[0].tolist() == [0] * 5  # the plain mean (0.62) follows the empty frames
    index, prob = offline(probs, groups, trusted)
    assert index.tolist() == [1] * 5 and np.allclose(prob, 0.6)
    # online: the empty frames decide until the first trusted frame, which then decides alone
    index, prob = online(probs, groups, trusted)
    assert index.tolist() == [0, 0, 1, 1, 1] and np.allclose(prob, [0.95, 0.95, 0.6, 0.6, 0.6])
    with pytest.raises(ValueError, match=r"expected trusted \(5,\), found \(4,\)"):
        online(probs, groups, trusted[:4])
    m = sequence_metrics(np.ones(5, np.int64), probs, groups, (0, 1), trusted=trusted)
    assert m["track_offline"]["correct"] == 5 and m["track_online"]["correct"] == 3
