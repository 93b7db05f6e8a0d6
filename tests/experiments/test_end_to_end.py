"""A training experiment end to end on a tiny cache: metrics, figures and summary written; a second invocation
trains nothing; a second experiment reuses the runs the first one trained; the rate path equals evaluate."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prinet.experiments import fusion, run_experiment
from prinet.experiments import input as input_experiment
from prinet.experiments.runner import open_context
from prinet.experiments.store import spec
from tests.experiments.conftest import FUSION_MODELS, tiny_settings

PNG = b"\x89PNG\r\n\x1a\n"


def test_fusion_writes_metrics_figure_and_summary(fusion_done):
    out, metrics, store = fusion_done
    assert sorted(s.model for s in store.trained) == ["depth_only", "image_only", "prinet"]
    stored = json.loads((out / "fusion" / "metrics.json").read_text())
    assert stored == metrics and set(stored["models"]) == {"Image Only", "PRI-Net"}
    pri = stored["models"]["PRI-Net"]
    assert pri["mean"]["mean"] == pytest.approx(np.mean([pri[a]["mean"] for a in "xyz"]))
    io_z, pri_z = stored["models"]["Image Only"]["z"]["mean"], pri["z"]["mean"]
    assert stored["z_reduction_pct"]["mean"] == pytest.approx(100 * (io_z - pri_z) / io_z)
    assert set(stored["baselines"]) >= {"lidar_cluster", "box_fit", "train_mean"}
    assert (out / "fusion" / "fig3_fusion.png").read_bytes()[:8] == PNG
    summary = (out / "fusion" / "summary.md").read_text()
    assert "lidar_cluster (baseline)" in summary and "26.3" in summary
    spec_json = json.loads((store.path(spec("prinet", 0)) / "spec.json").read_text())
    assert spec_json["train"]["max_steps"] == 2 and spec_json["model_config"]["latent_dim"] == 32


def test_a_second_invocation_trains_nothing(fusion_done, exp_cache, monkeypatch):
    out, metrics, _ = fusion_done
    monkeypatch.setattr(fusion, "MODELS", FUSION_MODELS)
    ctx = open_context(out, tiny_settings(exp_cache))
    again = run_experiment("fusion", out, tiny_settings(exp_cache), ctx)
    assert ctx.store.trained == [] and sorted(s.model for s in ctx.store.reused) == ["image_only", "prinet"]
    assert again["models"] == metrics["models"]


def test_input_reuses_the_image_only_run_of_fusion(fusion_done, exp_cache, monkeypatch):
    out, _, first = fusion_done
    monkeypatch.setattr(input_experiment, "MODELS", input_experiment.MODELS[:2])  # ROI + box, ROI only
    ctx = open_context(out, tiny_settings(exp_cache))
    run_experiment("input", out, tiny_settings(exp_cache), ctx)
    assert [s.model for s in ctx.store.trained] == ["image_only_roi"]
    assert [s.model for s in ctx.store.reused] == ["image_only"]
    assert ctx.store.path(spec("image_only", 0)) == first.path(spec("image_only", 0))
    shared = json.loads((out / "input" / "metrics.json").read_text())["models"]["ROI + box"]
    fusion = json.loads((out / "fusion" / "metrics.json").read_text())["models"]["Image Only"]
    assert shared["mean"] == fusion["mean"]


def test_a_run_killed_before_its_first_checkpoint_starts_again(fusion_done):
    _, _, store = fusion_done  # the fixture found Depth Only's folder holding a metrics.csv and nothing else
    run = spec("depth_only", 0)
    assert run in store.trained and store.finished(run)
    summary = json.loads((store.path(run) / "summary.json").read_text())
    assert summary["global_step"] == 2 and not summary["resumed"]


def test_the_rate_path_in_f32_equals_evaluate(fusion_done):
    from prinet.experiments.rate import payload_rmse

    out, _, store = fusion_done
    run = spec("prinet", 0)
    rates = payload_rmse(store.path(run), store.config.cache)
    offline = store.evaluate(run).metrics
    assert rates["f32"]["rmse_m"]["mean"] == pytest.approx(offline["rmse_mean_m"], abs=1e-5)
    k = rates["k"]
    assert k == 32 + 6 and rates["frames"] == offline["count"]  # the bottleneck's k and the class cue
    # payload: k values of 4 / 2 / 1 bytes (+ the i8 scale) in a message of fixed overhead
    f32, f16, i8 = (rates[d]["bytes_per_frame"] for d in ("f32", "f16", "i8"))
    # wire version 2: one blob of z, the i8 scale (4 bytes, i8 only), y_img and box; the dtype is a flag
    assert f32 - f16 == 2 * k and f16 - i8 == k - 4
    # under the switch (empty_fallback) a view with points is answered by y^l, which the latent's dtype cannot
    # move; every synthetic test view holds points
    assert rates["i8"]["rmse_m"]["mean"] == rates["f32"]["rmse_m"]["mean"]
