"""Empty views answered by their flight's box line (prinet.train.typed_box) in the evaluations of a PRI-Net run."""

import numpy as np
import pytest

from prinet.geometry.se3 import transform_points
from prinet.preprocess.cache import Cache
from prinet.preprocess.dataset import NoiseConfig
from prinet.storage import read_json, write_json
from prinet.train import evaluate_run
from prinet.train.typed_box import TYPED_BOX_FILE

EMPTIED = NoiseConfig(mask_ratio=1.0)  # every point dropped: every test view is empty


def linked(run, root):
    """A run folder whose files are links to ``run``'s, so that its ``typed_box.json`` is its own."""
    root.mkdir()
    for f in run.iterdir():
        if f.name != TYPED_BOX_FILE:
            (root / f.name).symlink_to(f)
    return root


def test_an_empty_view_gets_its_flights_box_line_moved_by_the_trust(deploy_run, tmp_path):
    run = linked(deploy_run.run, tmp_path / "run")
    result = evaluate_run(run, noise=EMPTIED)
    typed = result.typed_box
    assert typed["answered"] == result.metrics["count"] == result.no_points["count"]
    assert (
        read_json(run / TYPED_BOX_FILE)["trust"] == typed["trust"]
    )  # fitted once, on the validation flights
    assert all(0.0 <= t <= 1.0 for t in typed["trust"])
    network = typed["network_no_points"]["rmse_mean_m"]
    # trust 1 on every axis: the network's own answer
    write_json(run / TYPED_BOX_FILE, read_json(run / TYPED_BOX_FILE) | {"trust": [1.0, 1.0, 1.0]})
    assert evaluate_run(run, noise=EMPTIED).metrics["rmse_mean_m"] == pytest.approx(network, rel=1e-9)
    # half the points dropped: the views that keep one are the network's whatever the trust, the others move
    half = NoiseConfig(mask_ratio=0.5)
    one = evaluate_run(run, noise=half)
    write_json(run / TYPED_BOX_FILE, read_json(run / TYPED_BOX_FILE) | {"trust": [0.0, 0.0, 0.0]})
    zero = evaluate_run(run, noise=half)
    assert 0 < one.no_points["count"] < one.metrics["count"]
    assert zero.with_points["model"] == one.with_points["model"]
    assert zero.no_points["model"]["rmse_mean_m"] != one.no_points["model"]["rmse_mean_m"]


def test_trust_zero_answers_on_the_box_ray_at_a_types_depth(deploy_run, tmp_path):
    from prinet.train.baselines import box_rays
    from prinet.train.checkpoint import load_model
    from prinet.train.data import part_indices
    from prinet.train.evaluate import predict_outputs, typed_answers
    from prinet.train.records import read_run_record
    from prinet.train.typed_box import run_typed_box

    run = linked(deploy_run.run, tmp_path / "run")
    cache = Cache(deploy_run.cache)
    split = read_run_record(run).split
    test, train = part_indices(cache, split, "test"), part_indices(cache, split, "train")
    box = run_typed_box(run, read_run_record(run).model.config.classes, cache)
    box.trust = np.zeros(3)
    pred, probs = predict_outputs(load_model(run / "best.ckpt"), cache, test, EMPTIED)
    empty = np.ones(len(test), bool)
    answer = typed_answers(box, cache, train, test, pred, probs, empty)
    rect = transform_points(cache.rect_from_lidar, answer)
    bbox = cache.read(test, ("bbox",))["bbox"]
    np.testing.assert_allclose(
        rect / np.linalg.norm(rect, axis=1, keepdims=True), box_rays(bbox, cache.rectified_left), atol=1e-9
    )
    depths = np.stack(
        [box.rect_position(bbox, np.full(len(test), c), cache.rectified_left)[:, 2] for c in box.classes]
    )
    assert np.isclose(depths, rect[:, 2]).any(axis=0).all()  # each at the depth of one of the types
    # one flight, one type: every frame of a sequence got the same class's line
    seqs = cache.sequences[test].astype(str)
    for s in np.unique(seqs):
        rows = seqs == s
        which = {int(np.flatnonzero(np.isclose(depths[:, i], rect[i, 2]))[0]) for i in np.flatnonzero(rows)}
        assert len(which) == 1
    # nothing empty: nothing changed
    np.testing.assert_array_equal(typed_answers(box, cache, train, test, pred, probs, ~empty), pred)


def test_a_run_without_classes_answers_with_its_network(plain_run):
    assert evaluate_run(plain_run.run, noise=EMPTIED).typed_box is None
    assert not (plain_run.run / TYPED_BOX_FILE).exists()


def test_evaluate_prints_the_network_beside_the_box_line(deploy_run, tmp_path, capsys):
    from prinet.cli import main

    run = linked(deploy_run.run, tmp_path / "run")
    out = tmp_path / "eval.json"
    assert (
        main(["evaluate", "--run", str(run), "--mask-ratio", "1.0", "--out", str(out), "--no-progress"]) == 0
    )
    printed = capsys.readouterr().out
    network = read_json(out)["typed_box"]["network_no_points"]["rmse_mean_m"]
    line = next(x for x in printed.splitlines() if ".. its network alone" in x)
    assert f"{network:8.4f}" in line and "answered by their flight's box line" in line


def test_the_demo_compares_the_edge_with_evaluate_on_the_frames_with_a_point():
    from prinet.deploy.demo import dtype_table

    def rmse(mean):
        return {"x": mean, "y": mean, "z": mean, "mean": mean}

    edge = {"frames": 10, "frames_per_s": 5.0, "latency_p50_ms": 1.0, "latency_p99_ms": 2.0}
    edge |= {"rmse_m": rmse(0.9), "rmse_parts_m": {"with_points": rmse(0.08), "no_points": rmse(2.5)}}
    deploy = {"edge": edge, "dtypes": {"f32": {"bytes_per_frame": 179.0, "rmse_m": rmse(0.9)}}}
    last = dtype_table(deploy, 0.08).splitlines()[-1]
    assert (
        "on the frames with a point 0.0800 m vs offline `prinet evaluate` 0.0800 m (difference 0.0e+00 m)"
        in last
    )


def test_image_only_answers_are_the_clients_where_a_view_has_no_point_of_its_own(deploy_run):
    """What the sigma table measures along and across the ray (every view, its depth emptied): on a view without a
    point of its own that is exactly what the client answers; on the others, an image-only answer."""
    from prinet.train.checkpoint import load_model
    from prinet.train.data import part_indices
    from prinet.train.evaluate import image_only_answers, run_answers
    from prinet.train.records import read_run_record

    cache = Cache(deploy_run.cache)
    split = read_run_record(deploy_run.run).split
    train, indices = part_indices(cache, split, "train"), np.arange(len(cache))
    empty = cache.column("n_points")[indices] == 0
    assert empty.any() and not empty.all()
    loaded = load_model(deploy_run.run / "best.ckpt")
    natural = run_answers(deploy_run.run, loaded, cache, train, indices, empty)
    image_only = image_only_answers(loaded, cache, train, indices, natural, empty)
    np.testing.assert_allclose(image_only[empty], natural.position[empty], atol=1e-9)
    assert not np.allclose(image_only[~empty], natural.position[~empty], atol=1e-3)  # their points are gone


def test_predict_and_evaluate_shift_a_flights_line_alike(deploy_run, tmp_path):
    """With a flight shift (a residual that drifts along the flight) and each view's own trust, ``predict
    --no-track`` answers each empty frame as ``evaluate`` scores it, and both move those answers (the frames with
    a point stay the network's)."""
    import json

    from prinet.cli import main
    from prinet.train.flight_residuals import FlightResiduals
    from prinet.train.records import read_run_record
    from prinet.train.typed_box import FORMAT, VERSION, run_typed_box

    classes = read_run_record(deploy_run.run).model.config.classes
    box = run_typed_box(deploy_run.run, classes)
    run = linked(deploy_run.run, tmp_path / "run")
    box.residuals = FlightResiduals(0.03, 0.05, 0.5, 0.02)
    box.network_var = np.array([1e-3, 3e-3, 2e-3])  # each view's own trust, from its shifted line's variance
    write_json(run / TYPED_BOX_FILE, {"format": FORMAT, "version": VERSION, **box.to_dict()})
    summary = tmp_path / "s.json"
    args = ["--data", str(deploy_run.data), "--split", "test", "--no-progress", "--no-track"]
    assert (
        main(
            ["predict", "--run", str(run), *args, "--out", str(tmp_path / "p.csv"), "--summary", str(summary)]
        )
        == 0
    )
    printed = json.loads(summary.read_text())
    shifted, plain = evaluate_run(run, noise=NoiseConfig()), evaluate_run(deploy_run.run, noise=NoiseConfig())
    for axis in "xyz":
        assert printed["rmse_m"][axis] == pytest.approx(shifted.metrics["rmse_m"][axis], abs=1e-6)
    assert shifted.no_points["count"] > 0
    moved = shifted.no_points["model"]["rmse_mean_m"] - plain.no_points["model"]["rmse_mean_m"]
    assert abs(moved) > 1e-6
    box.network_var = None  # the constant trust: other answers on the same empty frames
    write_json(run / TYPED_BOX_FILE, {"format": FORMAT, "version": VERSION, **box.to_dict()})
    constant = evaluate_run(run, noise=NoiseConfig()).no_points["model"]["rmse_mean_m"]
    assert abs(constant - shifted.no_points["model"]["rmse_mean_m"]) > 1e-6
