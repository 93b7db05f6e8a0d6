"""Small synthetic caches shared by the training tests (written once per session, read-only afterwards)."""

from __future__ import annotations

import logging

import pytest

from tests.fixtures.synthetic_cache import make_synthetic_cache


@pytest.fixture(autouse=True)
def _quiet_lightning():
    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.WARNING)


@pytest.fixture(scope="session")
def tiny_cache(tmp_path_factory):
    """3 sequences x 8 samples of the quick profile: one test, one val and one train sequence (2 folds)."""
    return make_synthetic_cache(tmp_path_factory.mktemp("tiny_cache"), n_sequences=3, per_sequence=8, seed=1)


@pytest.fixture(scope="session")
def small_cache(tmp_path_factory):
    """10 sequences x 24 samples (quick profile): enough to learn the synthetic scene."""
    return make_synthetic_cache(
        tmp_path_factory.mktemp("small_cache"), n_sequences=10, per_sequence=24, seed=2
    )


@pytest.fixture(scope="session")
def tiny_run(tiny_cache, tmp_path_factory):
    """A finished one-epoch Depth Only run on ``tiny_cache`` (copy it before changing it)."""
    from prinet.train import TrainConfig, train_run

    run = tmp_path_factory.mktemp("tiny_run") / "run"
    train_run(
        run,
        tiny_cache,
        "depth_only",
        train=TrainConfig(n_folds=2, batch_size=4, max_epochs=1),
        progress=False,
    )
    return run
