"""Sequence-level splits: the paper's 8:2 train/test split and 5-fold cross-validation on the training part.

By default everything splits by *sequence* (a flight), so no frame of a held-out sequence — nor its
near-duplicate neighbours 30 ms away — is seen in training. ``SplitConfig.by = "frame"`` splits the
labelled frames instead (:func:`frame_split`): the paper's "8:2 split" does not say which it did, and the
``split`` experiment measures how much a frame split flatters every model; it is never the default. Splits are seeded and independent of the order in
which sequence keys are given (keys are sorted first). With ``sizes`` (frames per sequence) the test part and
the folds are balanced by frame count instead of sequence count.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

SPLIT_BY = ("sequence", "frame")


@dataclass(frozen=True)
class SplitConfig:
    """Fractions and seed of the splits (paper: 8:2, five folds); ``by``: ``sequence`` (default) or ``frame``."""

    test_fraction: float = 0.2
    n_folds: int = 5
    seed: int = 0
    by: str = "sequence"

    def __post_init__(self) -> None:
        if self.by not in SPLIT_BY:
            raise ValueError(f"SplitConfig.by: expected one of {list(SPLIT_BY)}, found {self.by!r}")
        if not 0.0 < self.test_fraction < 1.0:
            raise ValueError(
                f"SplitConfig.test_fraction: expected a value in (0, 1), found {self.test_fraction}"
            )
        if self.n_folds < 2:
            raise ValueError(f"SplitConfig.n_folds: expected at least 2 folds, found {self.n_folds}")


PARTS = ("train", "val", "test")


@dataclass(frozen=True)
class RunSplit:
    """The sequences of one run: ``test`` (held out), ``val`` (fold ``fold`` of ``n_folds``), ``train``.

    ``by`` is how it was split: ``sequence`` (the parts' sequences are disjoint), or ``frame``: then the
    sample indices of each part (``train_frames`` ...) are the split, and a sequence lists under every part
    that holds one of its frames. Records written before frame splits existed are sequence splits.
    """

    train: tuple[str, ...]
    val: tuple[str, ...]
    test: tuple[str, ...]
    fold: int
    n_folds: int
    test_fraction: float
    seed: int
    by: str = "sequence"
    train_frames: tuple[int, ...] = ()
    val_frames: tuple[int, ...] = ()
    test_frames: tuple[int, ...] = ()

    def sequences(self, part: str) -> tuple[str, ...]:
        if part not in PARTS:
            raise ValueError(f"split part: expected one of {list(PARTS)}, found {part!r}")
        return getattr(self, part)

    def frames(self, part: str) -> tuple[int, ...]:
        """The sample indices of ``part`` of a frame split."""
        self.sequences(part)  # checks the name
        return getattr(self, f"{part}_frames")


@dataclass(frozen=True)
class SequenceSplit:
    """Two disjoint sets of sequence keys (``test`` is the validation fold in cross-validation)."""

    train: tuple[str, ...]
    test: tuple[str, ...]


def _shuffled(keys: Sequence[str], seed: int) -> list[str]:
    unique = sorted(set(keys))
    if len(unique) != len(keys):
        dup = sorted(k for k in unique if list(keys).count(k) > 1)
        raise ValueError(f"sequence keys must be unique, found duplicates: {dup[:3]}")
    rng = np.random.default_rng(seed)
    return [unique[i] for i in rng.permutation(len(unique))]


def _sizes_for(keys: Sequence[str], sizes: Mapping[str, int] | None) -> dict[str, int]:
    if sizes is None:
        return {k: 1 for k in keys}
    missing = [k for k in keys if k not in sizes]
    if missing:
        raise ValueError(f"sizes: no frame count for sequence {missing[0]!r}")
    return {k: int(sizes[k]) for k in keys}


def train_test_split(
    keys: Sequence[str], test_fraction: float = 0.2, seed: int = 0, sizes: Mapping[str, int] | None = None
) -> SequenceSplit:
    """Split sequence keys into train and test, about ``test_fraction`` of the sequences (or frames) in test.

    At least one sequence goes to each side. Deterministic for (set of keys, seed, sizes).
    """
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"train_test_split: test_fraction must be in (0, 1), found {test_fraction}")
    if len(keys) < 2:
        raise ValueError(f"train_test_split: need at least 2 sequences, found {len(keys)}")
    order = _shuffled(keys, seed)
    size = _sizes_for(order, sizes)
    target = test_fraction * sum(size.values())
    test: list[str] = []
    total = 0
    for k in order[:-1]:  # the last one always stays in train
        if not test or abs(total + size[k] - target) < abs(total - target):
            test.append(k)
            total += size[k]
        if total >= target:
            break
    chosen = set(test)
    return SequenceSplit(train=tuple(sorted(k for k in order if k not in chosen)), test=tuple(sorted(test)))


def kfold(
    keys: Sequence[str], n_folds: int = 5, seed: int = 0, sizes: Mapping[str, int] | None = None
) -> tuple[SequenceSplit, ...]:
    """``n_folds`` folds grouped by sequence: every key is in exactly one fold's ``test`` (validation) part.

    Keys are shuffled (seeded) and dealt to the fold with the fewest frames so far (largest first when
    ``sizes`` is given), so folds are balanced.
    """
    if n_folds < 2:
        raise ValueError(f"kfold: n_folds must be at least 2, found {n_folds}")
    if len(keys) < n_folds:
        raise ValueError(f"kfold: {n_folds} folds need at least {n_folds} sequences, found {len(keys)}")
    order = _shuffled(keys, seed)
    size = _sizes_for(order, sizes)
    if sizes is not None:
        order = sorted(order, key=lambda k: -size[k])  # stable: the shuffle breaks ties
    folds: list[list[str]] = [[] for _ in range(n_folds)]
    load = np.zeros(n_folds)
    for k in order:
        f = int(np.argmin(load))  # lowest index among equal loads
        folds[f].append(k)
        load[f] += size[k]
    everything = set(order)
    return tuple(
        SequenceSplit(train=tuple(sorted(everything - set(fold))), test=tuple(sorted(fold))) for fold in folds
    )


def split_indices(groups: Sequence[str] | np.ndarray, split: SequenceSplit) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices of the train and test parts, given each sample's sequence key.

    Samples whose key is in neither part are left out of both. Shapes: groups (N,) -> (N_train,), (N_test,).
    """
    groups = np.asarray(groups)
    train = np.flatnonzero(np.isin(groups, list(split.train)))
    test = np.flatnonzero(np.isin(groups, list(split.test)))
    return train, test


def frame_split(
    n: int, test_fraction: float = 0.2, n_folds: int = 5, fold: int = 0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions ``0..n-1`` split by frame: about ``test_fraction`` test, the rest in ``n_folds`` folds of which
    ``fold`` validates. Seeded; every position is in exactly one part. Returns sorted (train, val, test).

    Shapes: -> (N_train,), (N_val,), (N_test,) int64
    """
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"frame_split: test_fraction must be in (0, 1), found {test_fraction}")
    if not 0 <= fold < n_folds:
        raise ValueError(f"frame_split: fold expected 0..{n_folds - 1}, found {fold}")
    n_test = min(max(1, int(round(test_fraction * n))), n - n_folds)
    if n_test < 1:
        raise ValueError(f"frame_split: {n} frames cannot make a test part and {n_folds} folds")
    order = np.random.default_rng(seed).permutation(n)
    folds = np.array_split(order[n_test:], n_folds)
    train = np.concatenate([f for i, f in enumerate(folds) if i != fold])
    return np.sort(train), np.sort(folds[fold]), np.sort(order[:n_test])
