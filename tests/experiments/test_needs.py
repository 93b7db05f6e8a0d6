"""Each experiment evaluates exactly the runs (and interference settings) its ``needs`` declares, so the planner's
list and time are the real ones: checked with a stand-in evaluation, no training."""

from __future__ import annotations

import dataclasses

import pytest

from prinet.experiments import ORDER, experiment
from prinet.experiments.runner import QUICK, Context, open_store


@dataclasses.dataclass
class Stub:
    """What the experiments read of an EvalResult."""

    metrics: dict
    baselines: dict
    baseline_train_mean: dict
    classification: dict
    run: str = "run"
    sequences: tuple = ("seq0",)


def _metrics(v: float) -> dict:
    return {"rmse_m": {"x": v, "y": v, "z": v}, "rmse_mean_m": v, "count": 7}


class Recording(Context):
    def evaluate(self, run, noise=None):
        from prinet.experiments.store import NO_NOISE

        self.calls.append((self.store.canonical(run), noise or NO_NOISE))
        m = _metrics(1.0)
        a = {"accuracy": 0.5}
        classes = {d: a for d in ("frame", "track_offline", "track_online", "sequences")}
        classes["baselines"] = {"size": a, "majority": a}
        return Stub(m, {"lidar_cluster": {"metrics": m}, "box_fit": {"metrics": m}}, m, classes)


@pytest.mark.parametrize("name", [n for n in ORDER if n != "data-volume"])
def test_measure_evaluates_exactly_what_needs_declares(name, tmp_path, monkeypatch):
    from prinet.experiments import rate

    monkeypatch.setattr(
        rate,
        "payload_rmse",
        lambda run, cache: (
            {"k": 8, "frames": 7}
            | {
                d: {"bytes_per_frame": 10.0, "rmse_m": {"x": 1, "y": 1, "z": 1, "mean": 1}}
                for d in rate.DTYPES
            }
        ),
    )
    settings = dataclasses.replace(QUICK, seeds=2, split_seeds=2, sweep_seeds=2)
    ctx = Recording(tmp_path, settings, open_store(tmp_path, settings))
    ctx.calls = []
    mod = experiment(name)
    metrics = mod.measure(ctx)
    declared = {(ctx.store.canonical(s), n) for s, n in mod.needs(settings)}
    assert set(ctx.calls) == declared and metrics["experiment"] == name
