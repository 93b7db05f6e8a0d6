"""It learns: PRI-Net (from random weights, bounded steps) beats predicting the training mean by 2x on held-out
sequences of a small synthetic quick-profile cache.

The bar of the issue is a test mean per-axis RMSE <= 50 % of the predict-the-training-mean baseline. 72 steps
(8 epochs x 9 batches of 16) reach 0.34-0.35 of it over seeds 0-2 (measured); the bound leaves that margin.
"""

import pytest

from prinet.train import TrainConfig, evaluate_run, train_run

STEPS_BOUND = 72


def test_prinet_halves_the_train_mean_baseline_in_bounded_steps(small_cache, tmp_path):
    cfg = TrainConfig(
        n_folds=4, batch_size=16, max_epochs=8, patience=8, lr_new=1e-3, lr_encoder=1e-4, seed=0
    )
    summary = train_run(tmp_path / "run", small_cache, "prinet", train=cfg, progress=False)
    assert summary["global_step"] <= STEPS_BOUND
    result = evaluate_run(tmp_path / "run")
    model, baseline = result.metrics["rmse_mean_m"], result.baseline_train_mean["rmse_mean_m"]
    assert result.metrics["count"] == 48  # two held-out sequences of 24
    assert model <= 0.5 * baseline, f"test mean RMSE {model:.3f} m vs baseline {baseline:.3f} m"
    assert result.rmse_mean_vs_baseline == model / baseline


@pytest.mark.slow
def test_prinet_two_stage_on_simulated_flights(tmp_path):
    """The same bar on simulator data: 40 of the demo's flights, the demo's training (about 10 min idle)."""
    from prinet.commands.demo import DEMO_STEPS, demo_train_config
    from prinet.demodata import preprocess_step, simulate_step
    from prinet.train import train_stages

    data = simulate_step(tmp_path, sequences=40, duration_s=8.0, seed=0, workers=2, progress=False)
    cache = preprocess_step(data, tmp_path, workers=2, progress=False)
    train_stages(tmp_path / "prinet", cache, "prinet", train=demo_train_config(DEMO_STEPS, 0), progress=False)
    result = evaluate_run(tmp_path / "prinet")
    assert result.rmse_mean_vs_baseline <= 0.5, result.metrics["rmse_m"]
