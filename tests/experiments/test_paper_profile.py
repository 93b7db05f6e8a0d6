"""The path a researcher takes to reproduce the paper, at a tiny size: ``prinet experiment all --profile paper``
(224-px crops and depth views, Table I's models, 5-fold cross-validation in both stages) on a simulated dataset
preprocessed with the paper profile, one optimiser step per fold, every experiment into its figures and the
report. The k sweeps are cut to k = 32 and the split comparison to Image Only and PRI-Net, so the plan is 12 runs
(60 folds) rather than 22 (docs/reproduce.md follows the whole plan)."""

from __future__ import annotations

import json
import shutil

import pytest

from prinet.experiments import ibnoise, rate, run_all, splat, split
from prinet.experiments.store import spec
from tests.experiments.conftest import FUSION_MODELS, tiny_settings

PNG = b"\x89PNG\r\n\x1a\n"
FIGURES = {
    "input": "fig2_input.png",
    "fusion": "fig3_fusion.png",
    "splat": "fig4_splat.png",
    "ib-noise": "table2_ib_noise.png",
    "data-volume": "fig5_data_volume.png",
    "rate": "rate.png",
    "split": "split.png",
}


@pytest.fixture
def paper_cache(tmp_path):
    from prinet.demodata import preprocess_step, simulate_step
    from prinet.profiles import cache_profile

    data = simulate_step(tmp_path, 10, 0.3, 0, 1, False)  # one sample in each of 7 flights; raw files too
    return preprocess_step(data, tmp_path, 1, False, config=cache_profile("paper"), suffix="_paper")


def test_every_paper_experiment_trains_end_to_end(paper_cache, tmp_path, monkeypatch):
    from prinet.experiments.runner import open_context
    from prinet.preprocess.cache import Cache
    from prinet.train.checkpoint import load_model

    sample = Cache(paper_cache).manifest["config"]["sample"]
    assert sample["roi"]["crop_hw"] == sample["depth_hw"] == [224, 224]
    monkeypatch.setattr(split, "MODELS", FUSION_MODELS)
    for module in (splat, ibnoise, rate):
        monkeypatch.setattr(module, "K", (32,))
    settings = tiny_settings(paper_cache, profile="paper", max_steps=1)
    out = tmp_path / "exp"
    try:
        report = run_all(out, settings).read_text()
        for name, figure in FIGURES.items():
            assert (out / name / figure).read_bytes()[:8] == PNG, name
            assert (out / name / "summary.md").is_file(), name
        assert (out / "ib-noise" / "table2.md").is_file()
        classify = json.loads((out / "classify" / "metrics.json").read_text())
        assert "skipped" in classify  # the paper profile trains no class head (Table I)
        for source in ("Fig. 2", "Fig. 3", "Fig. 4", "Table II", "Fig. 5"):
            assert f"| {source} |" in report, source
        store = open_context(out, settings).store
        runs = sorted(p for p in (out / "runs").iterdir() if p.is_dir())
        assert len(runs) == 12
        for run in runs:
            summary = json.loads((run / "summary.json").read_text())
            assert summary["cv"] and summary["n_folds"] == len(summary["folds"]) == 5, run.name
            assert (run / "best.ckpt").samefile(run / "folds" / str(summary["selected_fold"]) / "best.ckpt")
        pri = store.path(spec("prinet", 0))
        sources = json.loads((pri / "folds" / "2" / "config.json").read_text())["init"]["sources"]
        assert sorted(sources) == ["depth", "image"]  # each stage-2 fold starts from its own stage-1 folds
        assert all(s["checkpoint"].endswith("/folds/2/best.ckpt") for s in sources.values()), sources
        loaded = load_model(pri / "best.ckpt")
        assert loaded.config.crop_hw == (224, 224) and loaded.config.depth_hw == (224, 224)
        assert sum(p.numel() for p in loaded.model.parameters()) == 22_912_284  # Table I at k = 32
    finally:
        shutil.rmtree(out, ignore_errors=True)  # about 3 GB of checkpoints
