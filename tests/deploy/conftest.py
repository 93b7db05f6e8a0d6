"""A tiny simulated dataset, its quick-profile cache and a briefly trained PRI-Net run, shared by the deployment
tests (written once per session, read-only afterwards)."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import pytest


@dataclasses.dataclass(frozen=True)
class DeployRun:
    data: Path
    cache: Path
    run: Path


@pytest.fixture(scope="session")
def deploy_run(tmp_path_factory) -> DeployRun:
    """5 quick flights of 2 s (cameras at 10 Hz), cached with the quick profile, PRI-Net trained 4 steps
    (ray targets, k = 32): one test flight, the rest train/val."""
    from prinet.data.sim.simulator import load_scenario, simulate
    from prinet.preprocess.build import build_cache
    from prinet.profiles import cache_profile
    from prinet.train import TrainConfig, train_run

    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.WARNING)
    root = tmp_path_factory.mktemp("deploy")
    quick = load_scenario("quick")
    clocks = dataclasses.replace(quick.clocks, camera_hz=10.0, label_hz=5.0)
    simulate(dataclasses.replace(quick, duration_s=2.0, clocks=clocks), root / "data", sequences=5, seed=4)
    build_cache(root / "data", root / "cache", cache_profile("quick"), workers=1, progress=False)
    train = TrainConfig(n_folds=2, batch_size=4, max_steps=4, log_every_n_steps=1)
    train_run(root / "run", root / "cache", "prinet", train=train, progress=False)
    return DeployRun(root / "data", root / "cache", root / "run")
