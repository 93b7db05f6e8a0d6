"""Class metrics, the track decision per sequence, the class baselines, and evaluation's classification entry."""

import json
import math
import shutil

import numpy as np
import pytest

from prinet.cli import main
from prinet.config import to_dict
from prinet.data.sim.uav import DRONE_TYPES
from prinet.preprocess.cache import Cache
from prinet.preprocess.dataset import NoiseConfig
from prinet.train import evaluate_run
from prinet.train.checkpoint import load_model
from prinet.train.classify import class_metrics, majority_class, sequence_metrics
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


CLASS_NAMES = ("mavic3", "m30", "m300", "phantom4")  # class ids 0 to 3


def test_evaluate_carries_classification_and_the_confusion_png(tiny_run, tiny_cache, tmp_path, capsys):
    out = tmp_path / "test.json"
    assert main(["evaluate", "--run", str(tiny_run), "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "class accuracy, class head" in printed and "what predict writes (size where measured" in printed
    assert (tmp_path / "test_confusion.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    c = read_eval(out).classification
    # recompute the per-frame decision and the majority baseline from the model and the cache
    record, cache = read_run_record(tiny_run), Cache(tiny_cache)
    idx = part_indices(cache, record.split, "test")
    pred, probs = predict_outputs(load_model(tiny_run / "best.ckpt"), cache, idx)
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
    # what predict writes: each frame (all with a point) the published size nearest, in log scale, to its box's
    # size at the model's depth
    cam, bbox = cache.rectified_left, cache.read(idx, ("bbox",))["bbox"]
    z = (pred @ cache.rect_from_lidar[:3, :3].T + cache.rect_from_lidar[:3, 3])[:, 2]
    shown = np.sqrt(bbox[:, 6] * cam.width * bbox[:, 7] * cam.height) * z / math.sqrt(cam.fx * cam.fy)
    published = [math.sqrt(DRONE_TYPES[n].size_m[0] * DRONE_TYPES[n].size_m[1]) for n in CLASS_NAMES]
    expected = np.log(published) + size["params"]["log_scale"]
    nearest = classes[np.abs(np.log(shown)[:, None] - expected[None]).argmin(axis=1)]
    deployed = c["deployed"]
    assert deployed["frame"]["correct"] == int((nearest == true).sum()) and deployed["frame"]["count"] == len(
        idx
    )
    assert deployed["sequences"]["count"] == len(record.split.test)
    assert size["params"]["flight_sd"] > 0 and size["params"]["frame_sd"] > 0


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
