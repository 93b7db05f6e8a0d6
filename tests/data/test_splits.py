import numpy as np
import pytest

from prinet.data.splits import SequenceSplit, kfold, split_indices, train_test_split

KEYS = [f"train/seq{i}" for i in range(1, 21)]


def test_train_test_is_8_to_2_disjoint_and_seeded():
    s = train_test_split(KEYS, 0.2, seed=0)
    assert len(s.test) == 4 and len(s.train) == 16
    assert set(s.train) | set(s.test) == set(KEYS) and not set(s.train) & set(s.test)
    assert train_test_split(list(reversed(KEYS)), 0.2, seed=0) == s  # order of the input does not matter
    assert len({train_test_split(KEYS, 0.2, seed=k).test for k in range(6)}) >= 5  # the seed matters


def test_train_test_balances_frames_when_sizes_are_given():
    rng = np.random.default_rng(3)
    sizes = {k: int(n) for k, n in zip(KEYS, rng.integers(100, 2000, len(KEYS)))}
    s = train_test_split(KEYS, 0.2, seed=1, sizes=sizes)
    frac = sum(sizes[k] for k in s.test) / sum(sizes.values())
    assert abs(frac - 0.2) < max(sizes.values()) / sum(sizes.values())


def test_small_sets_keep_one_sequence_each_side():
    s = train_test_split(["a", "b"], 0.2, seed=5)
    assert len(s.train) == 1 and len(s.test) == 1
    with pytest.raises(ValueError, match="at least 2 sequences"):
        train_test_split(["a"], 0.2)
    with pytest.raises(ValueError, match="duplicates"):
        train_test_split(["a", "a", "b"], 0.2)


def test_kfold_every_sequence_validates_once():
    folds = kfold(KEYS[:13], n_folds=5, seed=2)
    assert len(folds) == 5
    tests = [k for f in folds for k in f.test]
    assert sorted(tests) == sorted(KEYS[:13])
    for f in folds:
        assert set(f.train) == set(KEYS[:13]) - set(f.test)
    assert sorted(len(f.test) for f in folds) == [2, 2, 3, 3, 3]
    assert kfold(KEYS[:13], 5, seed=2) == folds and kfold(KEYS[:13], 5, seed=3) != folds
    with pytest.raises(ValueError, match="need at least 5 sequences"):
        kfold(KEYS[:4], 5)


def test_kfold_balances_frames():
    rng = np.random.default_rng(0)
    sizes = {k: int(n) for k, n in zip(KEYS, rng.integers(100, 2000, len(KEYS)))}
    folds = kfold(KEYS, 5, seed=0, sizes=sizes)
    loads = [sum(sizes[k] for k in f.test) for f in folds]
    assert max(loads) - min(loads) <= max(sizes.values())


def test_split_indices():
    groups = np.array(["a", "b", "a", "c", "b"])
    tr, te = split_indices(groups, SequenceSplit(train=("a",), test=("b",)))
    assert tr.tolist() == [0, 2] and te.tolist() == [1, 4]
