"""A tiny synthetic cache and one finished ``fusion`` experiment on it, shared by the experiment tests."""

from __future__ import annotations

import logging

import pytest

from tests.fixtures.synthetic_cache import make_synthetic_cache


@pytest.fixture(autouse=True)
def _quiet_lightning():
    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.WARNING)


@pytest.fixture(scope="session")
def exp_cache(tmp_path_factory):
    """7 sequences x 8 samples (quick profile): a test part and the profile's 5 folds."""
    return make_synthetic_cache(tmp_path_factory.mktemp("exp_cache"), n_sequences=7, per_sequence=8, seed=3)


def tiny_settings(cache, **changes):
    """One seed everywhere, 2 optimiser steps per stage, the given cache."""
    from prinet.experiments.runner import Settings

    base = {"seeds": 1, "split_seeds": 1, "sweep_seeds": 1, "max_steps": 2, "cache": cache}
    return Settings(**{**base, **changes})


#: The fusion comparison cut to the two models its Z reduction needs (3 tiny runs with Depth Only's stage 1).
FUSION_MODELS = (("Image Only", "image_only"), ("PRI-Net", "prinet"))


@pytest.fixture(scope="session")
def fusion_done(exp_cache, tmp_path_factory):
    """``fusion`` (Image Only and PRI-Net) run once into a folder, its Depth Only run found killed before its
    first checkpoint: ``(out, stored metrics, the store that trained it)``."""
    from prinet.experiments import fusion, run_experiment
    from prinet.experiments.runner import open_context
    from prinet.experiments.store import spec

    out = tmp_path_factory.mktemp("exp")
    settings = tiny_settings(exp_cache)
    ctx = open_context(out, settings)
    killed = ctx.store.path(spec("depth_only", 0))
    killed.mkdir(parents=True)
    (killed / "metrics.csv").write_text("epoch,step\n")  # what a kill before the first validation leaves
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(fusion, "MODELS", FUSION_MODELS)
        metrics = run_experiment("fusion", out, settings, ctx)
    return out, metrics, ctx.store
