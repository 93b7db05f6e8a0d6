"""`prinet train` / `prinet evaluate` / demo helpers through the command line entry point."""

import json

import pytest

from prinet.cli import main
from prinet.commands.demo import class_table, rmse_table
from prinet.plots import plot_rmse
from prinet.preprocess.dataset import NoiseConfig
from prinet.train.records import EvalResult


def test_train_then_evaluate_with_noise(tiny_cache, tmp_path, capsys):
    run = tmp_path / "run"
    args = [
        "train",
        "--cache",
        str(tiny_cache),
        "--model",
        "depth_only",
        "--out",
        str(run),
        "--folds",
        "2",
        "--batch-size",
        "4",
        "--max-epochs",
        "1",
        "--seed",
        "0",
        "--no-progress",
    ]
    assert main(args) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["model"] == "depth_only" and line["global_step"] == 2
    assert main(args) == 1 and "--resume" in capsys.readouterr().err  # refuses to overwrite
    assert main([*args, "--resume"]) == 0  # finished: reused
    capsys.readouterr()
    assert (
        main(["evaluate", "--run", str(run), "--mask-size", "40", "--mask-ratio", "0.5", "--no-progress"])
        == 0
    )
    out = run / "eval" / "test_mask40_ratio0.5.json"
    result = json.loads(out.read_text())
    assert result["noise"] == {"mask_size_px": 40.0, "n_masks": 1, "mask_ratio": 0.5, "seed": 0}
    assert set(result["metrics"]["rmse_m"]) == {"x", "y", "z"} and result["metrics"]["count"] == 8
    assert [b["count"] for b in result["metrics"]["range_bins"]] and "RMSE / error" in capsys.readouterr().out
    assert (
        main(["evaluate", "--run", str(run), "--mask-size", "40", "--mask-ratio", "0.5", "--no-progress"])
        == 1
    )
    assert "--force" in capsys.readouterr().err
    clean = run / "eval" / "clean.json"
    assert (
        main(
            ["evaluate", "--run", str(run), "--out", str(clean), "--range-edges", "0,20,inf", "--no-progress"]
        )
        == 0
    )
    plain = json.loads(clean.read_text())
    assert len(plain["metrics"]["range_bins"]) == 2
    assert plain["metrics"]["rmse_mean_m"] != result["metrics"]["rmse_mean_m"]  # the noise changed the inputs


def test_bad_init_from_syntax_is_one_line(tiny_cache, tmp_path, capsys):
    code = main(
        [
            "train",
            "--cache",
            str(tiny_cache),
            "--model",
            "prinet",
            "--out",
            str(tmp_path / "r"),
            "--init-from",
            "image:runs/x",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "expected ROLE=RUN" in err[0]


def test_init_from_trains_as_stage_two(tiny_cache, tiny_run, tmp_path, capsys):
    """A stage-2 run by hand takes --fusion-point-dropout and --fusion-max-steps, as `--stages auto`'s stage 2
    does."""
    base = ["train", "--cache", str(tiny_cache), "--model", "prinet", "--init-from", f"depth={tiny_run}"]
    base += ["--folds", "2", "--batch-size", "4", "--fusion-max-steps", "1", "--no-progress"]
    for flag, value, fusion_flag in (
        ("--point-dropout", "0.3", "--fusion-point-dropout"),
        ("--max-steps", "5", "--fusion-max-steps"),
    ):
        code = main(base + ["--out", str(tmp_path / "refused"), flag, value])
        err = capsys.readouterr().err.strip().splitlines()
        assert (
            code == 1
            and len(err) == 1
            and f"{flag} is stage 1's" in err[0]
            and f"takes {fusion_flag}" in err[0]
        )
        assert not (tmp_path / "refused").exists()
    run = tmp_path / "fusion"
    assert main(base + ["--out", str(run), "--fusion-point-dropout", "0.25", "--no-freeze-copied"]) == 0
    config = json.loads((run / "config.json").read_text())
    train = config["train"]
    assert train["point_dropout"] == train["fusion_point_dropout"] == 0.25 and train["freeze_copied"] is False
    assert train["max_steps"] == train["fusion_max_steps"] == 1
    assert "encoder" in config["optimizer"]["groups"]  # fine-tuned: the copied depth encoder has its group


def _result(x, y, z, count=10):
    m = {"rmse_m": {"x": x, "y": y, "z": z}, "rmse_mean_m": (x + y + z) / 3, "count": count}
    baseline = {"rmse_m": {"x": 4.0, "y": 4.0, "z": 8.0}, "rmse_mean_m": 16 / 3}
    return EvalResult(
        "run",
        "m",
        "best.ckpt",
        "cache",
        None,
        "test",
        ("a", "b"),
        NoiseConfig(),
        m,
        baseline,
        m["rmse_mean_m"] / baseline["rmse_mean_m"],
        baselines={
            "lidar_cluster": {"metrics": {"rmse_m": {"x": 0.1, "y": 0.1, "z": 0.4}, "rmse_mean_m": 0.2}},
            "box_fit": {"metrics": {"rmse_m": {"x": 1.0, "y": 1.0, "z": 4.0}, "rmse_mean_m": 2.0}},
        },
    )


def test_demo_table_reports_the_z_change_and_plots(tmp_path):
    results = {
        "Image Only": _result(1.0, 1.0, 2.0),
        "Depth Only": _result(2.0, 2.0, 1.0),
        "PRI-Net": _result(0.9, 0.9, 1.5),
    }
    text, numbers = rmse_table(results)
    assert numbers["z_change_vs_image_only_pct"] == pytest.approx(-25.0)
    assert "-25.0 %" in text and "train mean (ceiling)" in text
    assert numbers["rmse_m"]["PRI-Net"]["mean"] == pytest.approx(3.3 / 3)
    # the floor beside every model: its rows, and each row's ratio to lidar_cluster
    assert (
        numbers["rmse_m"]["lidar_cluster (floor)"]["mean"] == 0.2 and numbers["rmse_m"]["box_fit"]["z"] == 4.0
    )
    pri_line = next(line for line in text.splitlines() if line.startswith("PRI-Net "))
    assert pri_line.split()[-1] == f"{(3.3 / 3) / 0.2:.2f}"
    plot_rmse(numbers["rmse_m"], tmp_path / "rmse.png")
    assert (tmp_path / "rmse.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_class_table_puts_the_baselines_beside_the_models():
    import dataclasses

    def acc(v, n=40):
        return {"accuracy": v, "count": n}

    c = {
        "frame": acc(0.85),
        "sequences": acc(1.0, 4),
        "baselines": {"majority": acc(0.3), "size": acc(0.8) | {"sequences": acc(0.75, 4)}},
        "deployed": {"frame": acc(0.9), "sequences": acc(1.0, 4)},
    }
    results = {
        "Image Only": _result(1.0, 1.0, 2.0),
        "PRI-Net": dataclasses.replace(_result(0.9, 0.9, 1.5), classification=c),
    }
    text, rows = class_table(results)
    # Image Only: no class head
    assert list(rows) == ["PRI-Net", "PRI-Net as predicted", "majority classifier", "size classifier"]
    assert rows["PRI-Net"] == {"frame": 0.85, "flights": 1.0} and rows["PRI-Net as predicted"]["frame"] == 0.9
    assert rows["size classifier"]["flights"] == 0.75 and rows["majority classifier"]["flights"] is None
    assert "40 test frames of 4 flights" in text and "85.0%" in text
    assert class_table({"Image Only": _result(1.0, 1.0, 2.0)}) == ("", None)
