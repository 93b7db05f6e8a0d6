"""Run splits by sequence, the epoch-seeded batch sampler, target statistics."""

import json

import numpy as np
import pytest

from prinet.config import from_dict, to_dict
from prinet.data.splits import RunSplit
from prinet.preprocess.cache import Cache
from prinet.train.config import TrainConfig
from prinet.train.data import EpochBatchSampler, part_indices, plan_split
from tests.fixtures.synthetic_cache import make_synthetic_cache


def test_split_is_by_sequence_and_folds_partition_the_training_part(small_cache):
    cache = Cache(small_cache)
    cfg = TrainConfig(n_folds=5)
    splits = [plan_split(cache, cfg.split, fold=i) for i in range(5)]
    test = set(splits[0].test)
    assert len(test) == 2  # 20% of 10 equal-sized sequences
    for s in splits:
        assert (
            set(s.test) == test and not set(s.train) & set(s.val) and not (set(s.train) | set(s.val)) & test
        )
        assert set(s.train) | set(s.val) | test == set(np.unique(cache.sequences))
    vals = [set(s.val) for s in splits]
    assert sum(len(v) for v in vals) == 8 and set().union(*vals) == set(splits[0].train) | set(splits[0].val)
    idx = {p: part_indices(cache, splits[1], p) for p in ("train", "val", "test")}
    assert sum(len(v) for v in idx.values()) == len(cache)
    for part, i in idx.items():  # samples follow their sequence
        assert set(cache.sequences[i]) == set(splits[1].sequences(part))
    assert plan_split(cache, cfg.split, fold=1) == splits[1]  # deterministic
    assert from_dict(RunSplit, json.loads(json.dumps(to_dict(splits[1])))) == splits[1]
    assert plan_split(cache, TrainConfig(n_folds=5, split_seed=3).split, 1).test != splits[1].test


def test_unlabelled_samples_never_enter_a_split(tmp_path):
    root = make_synthetic_cache(tmp_path, n_sequences=4, per_sequence=5)
    target = np.load(root / "shards" / "train__seq0002__00000" / "target.npy")
    target[[1, 3]] = np.nan
    np.save(root / "shards" / "train__seq0002__00000" / "target.npy", target)
    cache = Cache(root)
    split = plan_split(cache, TrainConfig(n_folds=2).split)
    every = np.concatenate([part_indices(cache, split, p) for p in ("train", "val", "test")])
    assert len(every) == 18 and np.isfinite(cache.target[every]).all()


def test_split_errors_name_the_problem(tmp_path, small_cache):
    cache = Cache(small_cache)
    with pytest.raises(ValueError, match="at least 11"):
        plan_split(cache, TrainConfig(n_folds=10).split)
    with pytest.raises(ValueError, match="fold: expected 0..4"):
        plan_split(cache, TrainConfig(n_folds=5).split, fold=5)
    other = make_synthetic_cache(tmp_path / "other", n_sequences=3, per_sequence=2)
    split = plan_split(cache, TrainConfig(n_folds=5).split)
    with pytest.raises(ValueError, match="not in this cache"):
        part_indices(Cache(other), split, "test")


def test_sampler_order_depends_on_seed_and_epoch_only():
    a, b = EpochBatchSampler(23, 5, seed=4), EpochBatchSampler(23, 5, seed=4)
    first = list(a)
    assert [len(x) for x in first] == [5, 5, 5, 5, 3] and len(a) == 5
    assert sorted(sum(first, [])) == list(range(23))
    a.set_epoch(1)
    assert list(a) != first
    b.set_epoch(1)
    assert list(a) == list(b)  # a resumed run (fresh sampler, same epoch) sees the same batches
    b.set_epoch(0)
    assert list(b) == first


def test_sampler_with_epoch_pairs_each_position_with_the_epoch():
    plain, paired = EpochBatchSampler(11, 4, seed=2), EpochBatchSampler(11, 4, seed=2, with_epoch=True)
    for s in (plain, paired):
        s.set_epoch(3)
    assert [[(p, 3) for p in b] for b in plain] == list(paired)


def test_sampler_shards_are_disjoint_and_even_across_ranks():
    shards = [EpochBatchSampler(23, 4, seed=0, rank=r, world_size=3) for r in range(3)]
    for s in shards:
        s.set_epoch(2)
    seen = [sum(list(s), []) for s in shards]
    assert [len(x) for x in seen] == [7, 7, 7]  # 23 - 23 % 3 = 21, 7 per rank
    assert len(set().union(*map(set, seen))) == 21
    val = [EpochBatchSampler(23, 4, shuffle=False, rank=r, world_size=3, even=False) for r in range(3)]
    assert sorted(sum((sum(list(s), []) for s in val), [])) == list(
        range(23)
    )  # evaluation: every sample once


def test_frame_split_shares_flights_between_parts_and_sequence_split_never_does(small_cache):
    cache = Cache(small_cache)
    seqs = cache.sequences.astype(str)
    by_seq = plan_split(cache, TrainConfig(n_folds=3).split)
    by_frame = plan_split(cache, TrainConfig(n_folds=3, split_by="frame").split)
    parts = {"seq": {p: part_indices(cache, by_seq, p) for p in ("train", "val", "test")}}
    parts["frame"] = {p: part_indices(cache, by_frame, p) for p in ("train", "val", "test")}
    for name, split in parts.items():  # both partition the labelled samples
        assert sorted(np.concatenate(list(split.values())).tolist()) == list(range(len(cache))), name
    assert not set(seqs[parts["seq"]["train"]]) & set(seqs[parts["seq"]["test"]])
    shared = set(seqs[parts["frame"]["train"]]) & set(seqs[parts["frame"]["test"]])
    assert len(shared) >= 5  # 10 flights of 24 frames, 48 test frames at random: most flights in both
    assert by_frame.by == "frame" and len(by_frame.test_frames) == round(0.2 * len(cache))
    assert from_dict(RunSplit, to_dict(by_frame)) == by_frame  # stored in config.json and read back
    assert plan_split(cache, TrainConfig(n_folds=3, split_by="frame").split) == by_frame  # seeded
    other = plan_split(cache, TrainConfig(n_folds=3, split_by="frame", split_seed=1).split)
    assert other.test_frames != by_frame.test_frames


def test_empty_views_stay_out_of_training_and_validation_but_not_the_test(tmp_path):
    from prinet.train.data import training_indices

    root = make_synthetic_cache(tmp_path, n_sequences=10, per_sequence=6)
    for shard in (root / "shards").iterdir():  # every other sample of every flight: no LiDAR point
        n = np.load(shard / "n_points.npy")
        n[::2] = 0
        np.save(shard / "n_points.npy", n)
    cache = Cache(root)
    split = plan_split(cache, TrainConfig(n_folds=5).split, fold=0)
    empty = cache.column("n_points") == 0
    kept = training_indices(cache, split)
    every = training_indices(cache, split, empty_views=True)
    for part in ("train", "val"):
        assert not empty[kept[part]].any() and len(kept[part]) == (~empty[every[part]]).sum()
        assert empty[every[part]].sum() == len(every[part]) // 2
    np.testing.assert_array_equal(kept["test"], part_indices(cache, split, "test"))
    assert empty[kept["test"]].any()
