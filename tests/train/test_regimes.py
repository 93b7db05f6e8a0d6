"""prinet.train.regimes (and bench/regimes.py): the regime table from per-sample predictions (hand-checked numbers), the mean over runs,
the refusal of a run without its stage-1 runs, and the prediction path against ``evaluate_run``."""

import numpy as np
import pytest

from bench import regimes as bench
from prinet.preprocess.cache import Cache
from prinet.preprocess.dataset import NoiseConfig
from prinet.train import evaluate_run
from prinet.train.regimes import Regime, mean_table, predict_run, regime_table

REGIMES = {
    "clean": Regime(NoiseConfig(), parts=None),
    "m20_r0.1": Regime(NoiseConfig(mask_size_px=20, mask_ratio=0.1)),
    "r0.9": Regime(NoiseConfig(mask_ratio=0.9)),
    "all": Regime(NoiseConfig(), every_sample=True, parts=("with_points", "no_points")),
}
# 5 test samples; the last one's depth view holds no LiDAR point, so only "all" keeps it.
TARGET = np.arange(15, dtype=np.float64).reshape(5, 3)
SAMPLES = {"clean": np.arange(4), "m20_r0.1": np.arange(4), "r0.9": np.arange(4), "all": np.arange(5)}
N_POINTS = {
    "clean": np.array([40, 40, 40, 40]),
    "m20_r0.1": np.array([36, 35, 37, 36]),  # nothing emptied
    "r0.9": np.array([5, 2, 0, 0]),  # samples 2 and 3 emptied
    "all": np.array([40, 40, 40, 40, 0]),
}


def errors(per_axis, per_sample=None):
    """Each regime's predictions: the target plus ``per_axis`` metres, times ``per_sample[regime]`` per sample."""
    out = {}
    for name, rows in SAMPLES.items():
        scale = np.ones(len(rows)) if per_sample is None else per_sample[name]
        out[name] = TARGET[rows] + scale[:, None] * np.asarray(per_axis, np.float64)
    return out


def preds(ours=1.0):
    # lidar_cluster: 0.5 m where points are left, 3.5 m on the emptied samples (it falls back to box_fit there)
    lidar = {name: np.where(n > 0, 0.5, 3.5) for name, n in N_POINTS.items()}
    return {
        "PRI-Net": errors((ours, ours, ours)),
        "Image Only": errors((4.0, 4.0, 4.0)),
        "Depth Only": errors((2.0, 2.0, 2.0)),
        "lidar_cluster": errors((1.0, 1.0, 1.0), lidar),
        "box_fit": errors((3.0, 3.0, 3.0)),
    }


def test_rmse_best_other_and_ratio_per_regime_and_part():
    table = regime_table(preds(), TARGET, N_POINTS, SAMPLES, REGIMES)
    clean = table["clean"]
    assert "parts" not in clean and clean["count"] == 4
    assert clean["rmse_m"]["Depth Only"] == {"x": 2.0, "y": 2.0, "z": 2.0, "mean": 2.0}
    assert clean["best_other"] == "lidar_cluster" and clean["ratio"] == pytest.approx(2.0)
    assert not clean["lowest_on_all_axes"]
    # r0.9: lidar_cluster sqrt((2 * 0.5^2 + 2 * 3.5^2) / 4) = 2.5 m, so Depth Only (2 m) is the best other
    r09 = table["r0.9"]
    assert r09["rmse_m"]["lidar_cluster"]["mean"] == pytest.approx(2.5)
    assert (r09["best_other"], r09["ratio"], r09["lowest_on_all_axes"]) == ("Depth Only", 0.5, True)
    kept, emptied = r09["parts"]["kept"], r09["parts"]["emptied"]
    assert (kept["count"], kept["best_other"], kept["ratio"]) == (2, "lidar_cluster", pytest.approx(2.0))
    assert emptied["count"] == 2 and emptied["rmse_m"]["lidar_cluster"]["mean"] == pytest.approx(3.5)
    assert (emptied["best_other"], emptied["ratio"]) == ("Depth Only", 0.5)
    assert table["m20_r0.1"]["parts"]["emptied"] == {"count": 0}
    assert table["m20_r0.1"]["parts"]["kept"]["count"] == 4
    no_points = table["all"]["parts"]["no_points"]
    assert no_points["count"] == 1 and no_points["rmse_m"]["lidar_cluster"]["mean"] == pytest.approx(3.5)
    assert table["all"]["parts"]["with_points"]["count"] == 4


def test_per_axis_ratios_take_the_lowest_other_on_each_axis():
    p = preds()
    p["PRI-Net"] = errors((0.1, 0.2, 0.3))
    p["lidar_cluster"] = errors((0.05, 0.4, 3.0))  # the best other: mean 1.15 m
    cell = regime_table(p, TARGET, N_POINTS, SAMPLES, REGIMES)["clean"]
    assert cell["rmse_m"]["PRI-Net"] == pytest.approx({"x": 0.1, "y": 0.2, "z": 0.3, "mean": 0.2})
    assert cell["best_other"] == "lidar_cluster" and cell["ratio"] == pytest.approx(0.2 / 1.15)
    # x and y: over lidar_cluster's 0.05 and 0.4 m; z: over Depth Only's 2 m
    assert cell["ratio_axes"] == pytest.approx({"x": 2.0, "y": 0.5, "z": 0.15})
    assert not cell["lowest_on_all_axes"]


def test_mean_over_runs_takes_best_other_and_ratio_from_the_means():
    one = regime_table(preds(ours=1.0), TARGET, N_POINTS, SAMPLES, REGIMES)
    n_points = {**N_POINTS, "m20_r0.1": np.array([36, 35, 0, 36])}  # this run's noise empties a sample
    three = regime_table(preds(ours=3.0), TARGET, n_points, SAMPLES, REGIMES)
    mean = mean_table([one, three])
    r09 = mean["r0.9"]
    assert r09["rmse_m"]["PRI-Net"]["mean"] == pytest.approx({"mean": 2.0, "std": np.sqrt(2.0), "n": 2})
    assert (r09["best_other"], r09["ratio"]) == ("Depth Only", pytest.approx(1.0))
    emptied = mean["m20_r0.1"]["parts"]["emptied"]  # samples in one run only: the mean of that run
    assert emptied["count"] == {"mean": 0.5, "std": pytest.approx(np.sqrt(0.5)), "n": 2}
    assert emptied["rmse_m"]["Depth Only"]["mean"] == {"mean": 2.0, "std": 0.0, "n": 1}


def test_points_left_must_match_the_samples():
    with pytest.raises(ValueError, match="regime r0.9: 3 points-left counts for 4 samples"):
        regime_table(preds(), TARGET, {**N_POINTS, "r0.9": np.array([1, 1, 1])}, SAMPLES, REGIMES)


def test_a_run_without_its_stage1_runs_is_refused_naming_the_folder(tmp_path):
    run = tmp_path / "run"
    (run / "stage1" / "depth_only").mkdir(parents=True)
    (run / "best.ckpt").touch()
    (run / "stage1" / "depth_only" / "best.ckpt").touch()
    with pytest.raises(SystemExit) as err:
        bench.main(["--runs", str(run)])
    assert str(err.value) == (
        f"bench/regimes.py: {run / 'stage1' / 'image_only'}: no such folder (expected a two-stage PRI-Net run)"
    )


def two_stage(run, tmp_path):
    """A two-stage layout whose three networks are all ``run`` (links, no copies of the checkpoints)."""
    root = tmp_path / "two"
    (root / "stage1").mkdir(parents=True)
    for f in run.iterdir():
        (root / f.name).symlink_to(f)
    for variant in ("image_only", "depth_only"):
        (root / "stage1" / variant).symlink_to(run)
    return root


def test_predictions_match_evaluate_run(tiny_run, tiny_cache, tmp_path):
    regimes = {"all": REGIMES["all"], "r0.9": REGIMES["r0.9"]}
    run = two_stage(tiny_run, tmp_path)
    table = regime_table(*predict_run(run, Cache(tiny_cache), "test", regimes), regimes)
    result = evaluate_run(tiny_run, noise=NoiseConfig(mask_ratio=0.9))
    r09 = table["r0.9"]
    assert r09["count"] == result.metrics["count"] == 8
    for network in ("PRI-Net", "Image Only", "Depth Only"):
        assert r09["rmse_m"][network]["mean"] == pytest.approx(result.metrics["rmse_mean_m"], rel=1e-9)
    for name in ("lidar_cluster", "box_fit"):
        expected = result.baselines[name]["metrics"]["rmse_mean_m"]
        assert r09["rmse_m"][name]["mean"] == pytest.approx(expected, rel=1e-9)
    assert r09["parts"]["emptied"]["count"] == result.no_points["count"]
    assert r09["parts"]["kept"]["count"] + r09["parts"]["emptied"]["count"] == 8
    assert table["all"]["parts"]["no_points"] == {"count": 0}  # every synthetic sample holds points
