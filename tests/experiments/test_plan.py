"""The planner lists every distinct run before anything trains; shared runs appear once; frame splits are
separate runs whose split mixes flights, sequence splits never do."""

from __future__ import annotations

import numpy as np
import pytest

from prinet.experiments.plan import SECONDS_PER_400_STEPS, describe_plan, plan, planned_runs
from prinet.experiments.runner import QUICK, open_store
from prinet.experiments.store import spec
from tests.experiments.conftest import tiny_settings


def test_quick_all_plan_shares_runs_and_fits_the_budget(tmp_path):
    store = open_store(tmp_path, QUICK)
    runs = planned_runs(["input", "fusion", "splat", "ib-noise", "rate", "split"], QUICK, store)
    assert len(runs) == len(set(runs)) == 42
    models = [r.model for r in runs]
    # 3 seeds of Image Only (sequence split), shared by input and fusion; 3 more under the frame split,
    # with Depth Only, Simple Concat and PRI-Net
    assert sum(r.model == "image_only" and r.split_by == "sequence" for r in runs) == 3
    assert sum(r.split_by == "frame" for r in runs) == 3 * 4
    assert models.count("prinet_mlp") == 4 and models.count("prinet_pointnet") == 4
    # PRI-Net k=32 of seed 0 is fusion's, splat's, ib-noise's and rate's: one run, 5 distinct evaluations
    k32 = [
        p for p in plan(["fusion", "splat", "ib-noise", "rate"], QUICK, store) if p.spec == spec("prinet", 0)
    ]
    assert len(k32) == 1 and k32[0].evaluations == 5
    assert store.canonical(spec("prinet", 0, 32)) == spec("prinet", 0) and store.key(
        spec("prinet", 0, 32)
    ) == store.key(spec("prinet", 0))
    for i, r in enumerate(runs):  # stage-1 runs come before the runs that use them
        if r.model in ("prinet", "simple_concat"):
            deps = {
                spec("image_only", r.seed, split_by=r.split_by),
                spec("depth_only", r.seed, split_by=r.split_by),
            }
            assert deps <= set(runs[:i])
    text, total = describe_plan(
        ["input", "fusion", "splat", "ib-noise", "rate", "split"], QUICK, store, False
    )
    assert "42 distinct runs (42 to train, 0 finished)" in text
    assert total < 2.5 * 3600 * 0.95  # the quick defaults leave a margin under 2.5 h


def test_stage_two_runs_are_planned_at_their_own_steps(tmp_path):
    import dataclasses

    store = open_store(tmp_path, QUICK)
    train = store.config.train
    assert (train.max_steps, train.fusion_max_steps) == (400, 800)
    costs = {p.spec.model: p.train_s for p in plan(["fusion"], QUICK, store)}
    # s per 400 steps on the reference machine, scaled to each stage's steps
    assert costs["prinet"] == SECONDS_PER_400_STEPS["prinet"] * 800 / 400
    assert costs["image_only"] == SECONDS_PER_400_STEPS["image_only"]
    small = dataclasses.replace(QUICK, max_steps=20)  # --max-steps: every stage of a small run
    small_train = small.train_config()
    assert (small_train.max_steps, small_train.fusion_max_steps) == (20, 20)


def test_the_paper_profile_plans_cross_validation_without_a_time(tmp_path):
    import dataclasses

    settings = dataclasses.replace(QUICK, profile="paper", cache=tmp_path / "cache")
    store = open_store(tmp_path, settings)
    assert store.config.cv and store.config.train.max_steps == -1 and store.config.model.crop_hw == (224, 224)
    text, total = describe_plan(["fusion"], settings, store, True)
    assert total is None and "epochs" in text


def test_frame_split_mixes_flights_sequence_split_never(exp_cache, tmp_path):
    from prinet.preprocess.cache import Cache
    from prinet.train.data import part_indices, plan_split

    store = open_store(tmp_path, tiny_settings(exp_cache))
    cache = Cache(exp_cache)
    seqs = cache.sequences.astype(str)
    shared = {}
    for by in ("sequence", "frame"):
        split = plan_split(cache, store.train_config(spec("prinet", 0, split_by=by)).split)
        train, test = (set(seqs[part_indices(cache, split, p)]) for p in ("train", "test"))
        shared[by] = train & test
    assert shared["sequence"] == set() and len(shared["frame"]) >= 2
    assert store.key(spec("prinet", 0, split_by="frame")) != store.key(spec("prinet", 0))
    assert np.all(store.train_config(spec("prinet", 0, split_by="frame")).split.by == "frame")


def _reference(tmp_path, profile: str, train: float, forward: float):
    from prinet.experiments.plan import read_reference, write_reference
    from prinet.models import list_models

    rows = [
        {"profile": profile, "variant": v, "train_samples_s": train, "fwd_samples_s": forward}
        for v in list_models()
    ]
    write_reference(tmp_path / "ref.json", "a test device", rows)
    return read_reference(tmp_path / "ref.json")


def test_a_device_reference_times_the_plan_from_its_rates(exp_cache, tmp_path):
    import dataclasses

    from prinet.preprocess.cache import Cache

    settings = dataclasses.replace(tiny_settings(exp_cache), max_steps=None)  # the quick recipe's steps
    store = open_store(tmp_path, settings, exp_cache)
    ref = _reference(tmp_path, "quick", train=64.0, forward=100.0)
    costs = {p.spec.model: p.train_s for p in plan(["fusion"], settings, store, ref)}
    batch = store.config.train.batch_size
    assert costs["image_only"] == 400 * batch / 64.0  # 400 steps of the batch at the training rate
    part = (
        len(Cache(exp_cache)) * (1 - store.config.train.test_fraction) * (1 - 1 / store.config.train.n_folds)
    )
    assert costs["prinet"] == pytest.approx(
        part / 100.0
    )  # frozen branches: each training sample encoded once
    text, total = describe_plan(["fusion"], settings, store, True, ref)
    evals = 4 * len(Cache(exp_cache)) * store.config.train.test_fraction / 100.0  # Fig. 3's 4 evaluations
    assert total == sum(costs.values()) + evals and "on a test device (device reference)" in text


def test_a_device_reference_bounds_the_paper_profile_by_its_epochs(exp_cache, tmp_path):
    import dataclasses
    import math

    from prinet.preprocess.cache import Cache

    settings = dataclasses.replace(tiny_settings(exp_cache), profile="paper", max_steps=None)
    store = open_store(tmp_path, settings, exp_cache)
    train = store.config.train
    ref = _reference(tmp_path, "paper", train=10.0, forward=20.0)
    text, total = describe_plan(["fusion"], settings, store, True, ref)
    part = len(Cache(exp_cache)) * (1 - train.test_fraction) * (1 - 1 / train.n_folds)
    per_run = train.max_epochs * math.ceil(part / train.batch_size) * train.batch_size / 10.0 * train.n_folds
    costs = {p.spec.model: p.train_s for p in plan(["fusion"], settings, store, ref)}
    assert costs["image_only"] == costs["depth_only"] == per_run  # at most max_epochs epochs, 5 folds
    assert costs["prinet"] == pytest.approx(part / 20.0 * train.n_folds)
    assert total is not None and "estimated at most" in text
    with pytest.raises(ValueError, match="no train rate of 'image_only' at the quick profile"):
        plan(["fusion"], dataclasses.replace(settings, profile="quick"), store, ref)


def test_a_bad_reference_is_one_error_naming_it(tmp_path):
    from prinet.experiments.plan import read_reference

    path = tmp_path / "ref.json"
    path.write_text('{"format": "prinet-device-reference", "version": 1, "device": "x", "train": 3}')
    with pytest.raises(ValueError, match=f"{path}: not a valid device reference"):
        read_reference(path)
    path.write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="expected format 'prinet-device-reference'"):
        read_reference(path)
