"""`prinet predict` answers every instant asked (a template row for row, every label) with its flight's class,
`prinet score` scores it against every label and agrees with `prinet evaluate` on the frames both cover; bad
templates are one line."""

import dataclasses
import json

import numpy as np
import pytest

from prinet.cli import main
from prinet.data.mmaud import open_dataset
from prinet.data.results import read_results_csv
from prinet.deploy.detail import read_detail_csv
from prinet.train.crop_class import run_crop_classifier


def _test_flight(deploy_run):
    from prinet.train.records import read_run_record

    (key,) = read_run_record(deploy_run.run).split.sequences("test")
    return open_dataset(deploy_run.data).sequence(key)


def _template(path, rows):
    path.write_text(
        "Sequence,Timestamp,Position,Classification\n" + "".join(f"{s},{t!r},,\n" for s, t in rows)
    )
    return path


def template_class(deploy_run, template) -> tuple[tuple[int, float], list[int]]:
    """The offline decision over the frames paired on a one-flight template's rows (the size decision over its
    frames with a LiDAR point, :func:`size_classes`; where none has one, the class id of the mean of the
    in-process server part's probabilities, and that mean's largest value; times the crop classifier's reading
    over the flight, :func:`looks_classes`), and the frames' own classes."""
    from prinet.deploy.engine import TorchServer
    from prinet.deploy.pipeline import open_pipeline
    from tests.deploy.conftest import looks_classes, size_classes, stacked

    deployment, pipeline, queries = open_pipeline(deploy_run.run, deploy_run.data, template=template)
    frames = list(pipeline.frames(queries.samples))
    pos, _, probs = TorchServer(deployment).locate(*stacked(frames), [f.empty for f in frames])
    own_size, running_size = size_classes(deployment, frames, pos)
    seen = ~np.asarray([f.empty for f in frames])
    # one flight, in time order: its last running decision is over all of its frames, times the crop
    # classifier's reading of them
    own_looks, running_looks = looks_classes(deployment, frames)
    mean = running_size[-1] if seen.any() else probs.astype(np.float64).mean(axis=0)
    mean = mean * np.exp(running_looks[-1] - running_looks[-1].max())
    mean /= mean.sum()
    own = np.where(seen[:, None], own_size, probs) * np.exp(own_looks - own_looks.max(axis=1, keepdims=True))
    classes = np.asarray(deployment.classes)
    return (int(classes[mean.argmax()]), float(mean.max())), classes[own.argmax(axis=1)].tolist()


def test_a_template_is_answered_row_for_row(deploy_run, tmp_path):
    seq = _test_flight(deploy_run)
    labels = seq.timestamps("ground_truth")
    rows = [(seq.name, float(t)) for t in labels[::-1]] + [(seq.name, float(labels[0] + 0.13))]
    template = _template(tmp_path / "template.csv", rows)
    out = tmp_path / "r.csv"
    argv = ["predict", "--run", str(deploy_run.run), "--data", str(deploy_run.data), "--no-progress"]
    assert (
        main([*argv, "--template", str(template), "--out", str(out), "--summary", str(tmp_path / "s.json")])
        == 0
    )
    got = read_results_csv(out)
    assert [(r.sequence, r.timestamp) for r in got] == rows
    assert all(np.isfinite(r.position).all() for r in got)
    counts = json.loads((tmp_path / "s.json").read_text())["answers"]
    # each row is paired on its own time, so the row between two labels has a camera frame of its own
    assert sum(counts.values()) == len(rows) and counts["frame"] >= len(rows) - 1
    detail = read_detail_csv(tmp_path / "r.detail.csv")
    assert (detail.sigma > 0).all() and np.isfinite(detail.frame_position[-1]).all()
    # every row gets its flight's class: the size decision over every frame paired on its rows
    (cls, prob), own = template_class(deploy_run, template)
    summary = json.loads((tmp_path / "s.json").read_text())
    assert [r.classification for r in got] == [cls] * len(rows) and len(own) == summary["frames"]
    np.testing.assert_allclose(detail.class_prob, prob, rtol=1e-9)
    framed = np.isfinite(detail.frame_position).all(axis=1)  # the rows a frame answered: its own class
    assert sorted(detail.frame_class[framed].tolist()) == sorted(own)  # one frame per row
    assert (detail.frame_class[~framed] == -1).all() and np.isnan(detail.frame_class_prob[~framed]).all()


@pytest.mark.parametrize(
    "rows, message",
    [
        ([("seq9999", 0.0)], "template.csv:2: sequence 'seq9999' is not in --data"),
        ([("SEQ", 1.0), ("SEQ", 1.0)], "template.csv:3: duplicate of row 2"),
        ([("SEQ", 1.0e6)], "template.csv:2: time 1000000.0 is far outside flight"),
    ],
)
def test_a_bad_template_is_one_line_naming_the_row(deploy_run, tmp_path, capsys, rows, message):
    seq = _test_flight(deploy_run)
    t0 = float(seq.timestamps("ground_truth")[0])
    rows = [(seq.name if s == "SEQ" else s, t0 + t if t < 1e5 else t) for s, t in rows]
    template = _template(tmp_path / "template.csv", rows)
    argv = ["predict", "--run", str(deploy_run.run), "--data", str(deploy_run.data), "--no-progress"]
    assert main([*argv, "--template", str(template), "--out", str(tmp_path / "r.csv")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0].replace(str(tmp_path) + "/", ""), err
    assert not (tmp_path / "r.csv").exists()


def test_malformed_and_empty_files_are_one_line(deploy_run, tmp_path, capsys):
    bad = tmp_path / "template.csv"
    bad.write_text("Sequence,Timestamp\nseq0001,noon\n")
    argv = ["predict", "--run", str(deploy_run.run), "--data", str(deploy_run.data), "--no-progress"]
    assert main([*argv, "--template", str(bad), "--out", str(tmp_path / "r.csv")]) == 1
    assert "template.csv:2: Timestamp 'noon' is not a number" in capsys.readouterr().err
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    assert main(["score", "--results", str(empty), "--data", str(deploy_run.data)]) == 1
    assert "empty.csv: empty file" in capsys.readouterr().err


def test_every_label_answered_and_score_agrees_with_evaluate(deploy_run, tmp_path):
    from prinet.preprocess.dataset import NoiseConfig
    from prinet.train import evaluate_run

    common = [
        "--run",
        str(deploy_run.run),
        "--data",
        str(deploy_run.data),
        "--split",
        "test",
        "--no-progress",
    ]
    summary = tmp_path / "frames.json"
    assert (
        main(
            [
                "predict",
                *common,
                "--no-track",
                "--out",
                str(tmp_path / "frames.csv"),
                "--summary",
                str(summary),
            ]
        )
        == 0
    )
    assert main(["predict", *common, "--out", str(tmp_path / "track.csv")]) == 0
    seq = _test_flight(deploy_run)
    tracked = read_results_csv(tmp_path / "track.csv")
    assert [r.timestamp for r in tracked] == seq.timestamps("ground_truth").tolist()  # every label, in order
    score_args = ["--data", str(deploy_run.data), "--run", str(deploy_run.run), "--split", "test"]
    assert main(["score", "--results", str(tmp_path / "frames.csv"), *score_args]) == 0
    assert main(["score", "--results", str(tmp_path / "track.csv"), *score_args]) == 0
    frames = json.loads((tmp_path / "frames.score.json").read_text())
    track = json.loads((tmp_path / "track.score.json").read_text())
    assert track["coverage"] == 1.0 and track["answered"] == track["labels"] == len(tracked)
    ev = evaluate_run(deploy_run.run, deploy_run.cache, NoiseConfig(), "test")
    assert frames["answered_labels"]["count"] == ev.metrics["count"]
    printed = json.loads(summary.read_text())  # predict's own per-frame RMSE: what its CSV holds
    for axis in "xyz":
        assert abs(frames["answered_labels"]["rmse_m"][axis] - ev.metrics["rmse_m"][axis]) <= 1e-6
        assert abs(printed["rmse_m"][axis] - ev.metrics["rmse_m"][axis]) <= 1e-6
    assert ev.no_points["count"] > 0  # frames the client answers by their flight's box line
    network = printed["rmse_parts_m"]["no_points_network"]["mean"]
    assert network == pytest.approx(ev.typed_box["network_no_points"]["rmse_mean_m"], abs=1e-6)
    assert (tmp_path / "track.plots" / f"{seq.name}.png").stat().st_size > 10_000
    assert ev.uncertainty["all"]["count"] == ev.metrics["count"]
    crop = ev.classification["crop"]  # the run's crop classifier alone, beside what predict writes with it
    assert crop["frame"]["count"] == ev.classification["deployed"]["frame"]["count"] == ev.metrics["count"]
    net = run_crop_classifier(deploy_run.run, tuple(ev.classification["classes"]))
    assert crop["weight"] == pytest.approx(1 / float(net.temperature))  # read at weight 1, its weight beside


def test_predict_fuses_the_bearing_of_a_frame_left_out_where_the_table_holds_it(
    deploy_run, deployment, tmp_path
):
    """A run whose sigma table holds the error along and across the ray: ``predict`` answers an image-only frame
    the track left out with the track's answer fused with it (closer to the frame across its ray), and every other
    row as the run without it."""
    from prinet.geometry.se3 import invert
    from prinet.preprocess.cache import Cache
    from prinet.storage import write_json
    from prinet.train.uncertainty import FORMAT, UNCERTAINTY_FILE, VERSION, RaySigma, ray_parts

    assert deployment.sigma.ray is None  # 15 validation views: under MIN_BIN, no ray of its own
    run = tmp_path / "run"
    run.mkdir()
    for f in deploy_run.run.iterdir():
        if f.name != UNCERTAINTY_FILE:
            (run / f.name).symlink_to(f)
    centre = invert(Cache(deploy_run.cache).rect_from_lidar)[:3, 3]
    ray = RaySigma(tuple(centre), (100.0,) * 4, (5.0,) * 4)  # a model trained 4 steps: metres off
    table = dataclasses.replace(deployment.sigma, ray=ray)
    write_json(run / UNCERTAINTY_FILE, {"format": FORMAT, "version": VERSION, **table.to_dict()})
    common = ["--data", str(deploy_run.data), "--split", "test", "--no-progress", "--track", "causal"]
    assert main(["predict", "--run", str(deploy_run.run), *common, "--out", str(tmp_path / "a.csv")]) == 0
    assert main(["predict", "--run", str(run), *common, "--out", str(tmp_path / "b.csv")]) == 0
    a, b = read_detail_csv(tmp_path / "a.detail.csv"), read_detail_csv(tmp_path / "b.detail.csv")
    left_out = b.empty & np.isfinite(b.frame_position).all(axis=1) & ~b.gated
    assert left_out.any()
    np.testing.assert_array_equal(b.position[~left_out], a.position[~left_out])
    np.testing.assert_array_equal(b.frame_position, a.frame_position)
    _, across_a = ray_parts(
        a.position[left_out] - a.frame_position[left_out], a.frame_position[left_out], centre
    )
    _, across_b = ray_parts(
        b.position[left_out] - b.frame_position[left_out], b.frame_position[left_out], centre
    )
    assert (np.linalg.norm(across_b, axis=1) < np.linalg.norm(across_a, axis=1)).all()
