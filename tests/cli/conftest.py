"""Tiny data shared by the hostile-input tests of every command (written once per session, then read-only;
a case that damages data copies it first)."""

from __future__ import annotations

import dataclasses
import logging

import pytest

from tests.fixtures.cli import SCENARIO
from tests.fixtures.synthetic_cache import make_synthetic_cache


@pytest.fixture(autouse=True)
def _quiet_lightning():
    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.WARNING)


@pytest.fixture(scope="session")
def scenario(tmp_path_factory):
    """A scenario YAML: 2 flights of 1.5 s of the quick rig."""
    path = tmp_path_factory.mktemp("scenario") / "tiny.yaml"
    path.write_text(SCENARIO)
    return path


@pytest.fixture(scope="session")
def sim_data(scenario, tmp_path_factory):
    from prinet.data.sim.simulator import load_scenario, simulate

    root = tmp_path_factory.mktemp("sim") / "data"
    simulate(load_scenario(scenario), root, seed=5)
    return root


@pytest.fixture(scope="session")
def sim_cache(sim_data, tmp_path_factory):
    from prinet.preprocess.build import build_cache
    from prinet.profiles import cache_profile

    out = tmp_path_factory.mktemp("sim_cache") / "cache"
    build_cache(
        sim_data, out, dataclasses.replace(cache_profile("quick"), shard_size=16), workers=1, progress=False
    )
    return out


@pytest.fixture(scope="session")
def syn_cache(tmp_path_factory):
    """3 synthetic sequences x 8 samples (quick sizes): one test, one val and one train sequence (2 folds)."""
    return make_synthetic_cache(tmp_path_factory.mktemp("syn_cache"), n_sequences=3, per_sequence=8, seed=1)


@pytest.fixture(scope="session")
def syn_run(syn_cache, tmp_path_factory):
    """A finished 2-step Depth Only run on ``syn_cache`` (copy it before changing it)."""
    from prinet.train import TrainConfig, train_run

    run = tmp_path_factory.mktemp("syn_run") / "run"
    train_run(
        run, syn_cache, "depth_only", train=TrainConfig(n_folds=2, batch_size=4, max_steps=2), progress=False
    )
    return run
