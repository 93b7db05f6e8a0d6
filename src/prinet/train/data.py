"""The data side of training: which samples a run uses (split by sequence), in which order, and the DataModule.

A run's split is fixed once, from the cache's labelled samples (finite target): the 8:2 test split by
sequence (:func:`prinet.data.splits.train_test_split`, balanced by frame count), then grouped folds of the
training part (:func:`prinet.data.splits.kfold`); fold ``i`` validates, the others train. The sequence lists
are stored in the run's ``config.json``, so evaluation reads the very same test sequences. A frame split
(``split_by: frame``, :func:`prinet.data.splits.frame_split`) stores the sample indices of each part instead.

Data order is a function of ``(seed, epoch)`` only (:class:`EpochBatchSampler`), so a resumed run sees the
same batches as an uninterrupted one, and under DDP each rank takes a disjoint, equal-sized share.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
from torch.utils.data import DataLoader, Sampler

from prinet.data.splits import PARTS, RunSplit, SplitConfig, frame_split, kfold, train_test_split
from prinet.preprocess.cache import MANIFEST, Cache
from prinet.preprocess.dataset import CacheDataset, NoiseConfig, Occlusion, PointDropout, collate_batches
from prinet.train.records import RunRecord, read_run_record

NO_NOISE = NoiseConfig()


def labelled_mask(cache: Cache) -> np.ndarray:
    """Samples with a finite target (unlabelled samples carry NaN and never train or evaluate). (N,) bool."""
    return np.isfinite(cache.target).all(axis=1)


def cache_classes(cache: Cache) -> tuple[int, ...]:
    """The class ids (>= 0) the cache's labelled samples carry, sorted: the class head's outputs, in order."""
    ids = cache.column("class_id")[labelled_mask(cache)]
    return tuple(int(c) for c in np.unique(ids[ids >= 0]))


def check_classes(classes: tuple[int, ...], cache: Cache, owner: str) -> None:
    """Refuse ``cache`` when its labels hold a class id that ``owner`` (``"run RUN"``), a model with class head
    ``classes``, does not know."""
    unknown = sorted(set(cache_classes(cache)) - set(classes))
    if classes and unknown:
        raise ValueError(
            f"{cache.root}: its labels hold class ids {unknown} that {owner} does not know (its classes, in "
            f"order: {list(classes)}); MMAUD publishes no id order, so a run keeps the one it trained with"
        )


def plan_split(cache: Cache, cfg: SplitConfig, fold: int = 0) -> RunSplit:
    """The split of a run on ``cache``: test by sequence, then fold ``fold`` of the training part validates."""
    if len(cache) == 0:
        raise ValueError(f"{cache.root}: the cache holds no samples (empty manifest); nothing to train on")
    labelled = labelled_mask(cache)
    if not labelled.any():
        raise ValueError(
            f"{cache.root}: none of the {len(cache)} samples has a finite target; nothing to train on"
        )
    if not 0 <= fold < cfg.n_folds:
        raise ValueError(f"fold: expected 0..{cfg.n_folds - 1} (n_folds={cfg.n_folds}), found {fold}")
    if cfg.by == "frame":
        return plan_frame_split(cache, cfg, fold)
    seqs, counts = np.unique(cache.sequences[labelled].astype(str), return_counts=True)
    sizes = dict(zip(seqs.tolist(), counts.tolist()))
    need = cfg.n_folds + 1
    if len(seqs) < need:
        raise ValueError(
            f"{cache.root}: {len(seqs)} labelled sequences; a test split plus {cfg.n_folds} folds needs at "
            f"least {need} (use fewer folds, e.g. --folds 2, or a cache with more sequences)"
        )
    outer = train_test_split(list(seqs), cfg.test_fraction, cfg.seed, sizes=sizes)
    if len(outer.train) < cfg.n_folds:
        raise ValueError(
            f"{cache.root}: the training part has {len(outer.train)} sequences, fewer than n_folds={cfg.n_folds}"
        )
    inner = kfold(list(outer.train), cfg.n_folds, cfg.seed, sizes=sizes)[fold]
    return RunSplit(inner.train, inner.test, outer.test, fold, cfg.n_folds, cfg.test_fraction, cfg.seed)


def plan_frame_split(cache: Cache, cfg: SplitConfig, fold: int) -> RunSplit:
    """A frame split of ``cache``'s labelled samples (neighbouring frames of one flight land in every part)."""
    labelled = np.flatnonzero(labelled_mask(cache))
    if len(labelled) < cfg.n_folds + 1:
        raise ValueError(
            f"{cache.root}: {len(labelled)} labelled samples; a frame split with {cfg.n_folds} folds needs "
            f"at least {cfg.n_folds + 1}"
        )
    parts = dict(
        zip(
            ("train", "val", "test"),
            frame_split(len(labelled), cfg.test_fraction, cfg.n_folds, fold, cfg.seed),
        )
    )
    frames = {p: labelled[parts[p]] for p in PARTS}
    seqs = cache.sequences.astype(str)
    names = {p: tuple(sorted(set(seqs[frames[p]].tolist()))) for p in PARTS}
    return RunSplit(
        names["train"],
        names["val"],
        names["test"],
        fold,
        cfg.n_folds,
        cfg.test_fraction,
        cfg.seed,
        by="frame",
        **{f"{p}_frames": tuple(int(i) for i in frames[p]) for p in PARTS},
    )


def open_run_cache(run: Path, cache: str | Path | None, missing: str, to: str) -> tuple[RunRecord, Cache]:
    """The record of ``run`` and its training cache (``cache``: where it now is, default the path the run
    recorded), for a file ``missing`` from the run that the cache is needed ``to`` make; a cache that is gone is
    an error saying so."""
    record = read_run_record(run)
    root = Path(cache) if cache is not None else Path(record.data.cache)
    if not (root / MANIFEST).is_file():
        raise ValueError(
            f"--run {run}: no {missing} and its cache {root} is gone; pass --cache with a cache built by the "
            f"same config, to {to}"
        )
    return record, Cache(root)


def part_indices(cache: Cache, split: RunSplit, part: str) -> np.ndarray:
    """Labelled sample indices of ``part`` (train/val/test); a sequence missing from the cache is an error."""
    if split.by == "frame":
        idx = np.asarray(split.frames(part), np.int64)
        if len(idx) and (idx.max() >= len(cache) or idx.min() < 0):
            raise ValueError(
                f"{cache.root}: the run's frame split names sample {int(idx.max())}, but the cache holds "
                f"{len(cache)}; evaluate on the cache the run was trained on"
            )
        return idx[labelled_mask(cache)[idx]]
    wanted = split.sequences(part)
    present = set(np.unique(cache.sequences.astype(str)).tolist())
    missing = [s for s in wanted if s not in present]
    if missing:
        raise ValueError(
            f"{cache.root}: the run's {part} sequences {missing[:3]} are not in this cache "
            f"({len(missing)} missing); evaluate on the cache the run was trained on"
        )
    sel = np.isin(cache.sequences.astype(str), list(wanted)) & labelled_mask(cache)
    return np.flatnonzero(sel)


def training_indices(cache: Cache, split: RunSplit, empty_views: bool = False) -> dict[str, np.ndarray]:
    """:func:`part_indices` of every part; without ``empty_views`` (``TrainConfig.empty_views``) the train and val
    parts leave out the samples whose depth view holds no LiDAR point (the test part keeps them)."""
    indices = {part: part_indices(cache, split, part) for part in PARTS}
    if not empty_views:
        n_points = cache.column("n_points")
        indices |= {part: indices[part][n_points[indices[part]] > 0] for part in ("train", "val")}
    return indices


class EpochBatchSampler(Sampler[list[int]]):
    """Batches of positions ``0..n-1``; the order depends only on ``(seed, epoch)`` (Lightning calls ``set_epoch``).

    ``shuffle``: a fresh seeded permutation each epoch (else ascending). With ``world_size > 1`` rank ``r``
    takes positions ``r, r + w, r + 2w, ...`` of it; ``even`` (training) first drops the last ``n mod w`` so
    every rank runs the same number of steps and no sample is seen twice in an epoch. ``with_epoch``: batches
    of ``(position, epoch)`` pairs, for a dataset whose augmentation depends on the epoch.
    """

    def __init__(
        self,
        n: int,
        batch_size: int,
        seed: int = 0,
        shuffle: bool = True,
        rank: int = 0,
        world_size: int = 1,
        even: bool = True,
        with_epoch: bool = False,
    ) -> None:
        if n < 1 or batch_size < 1 or not 0 <= rank < world_size:
            raise ValueError(
                f"EpochBatchSampler: bad n={n}, batch_size={batch_size}, rank={rank}/{world_size}"
            )
        self.n, self.batch_size, self.seed, self.shuffle = n, batch_size, seed, shuffle
        self.rank, self.world_size, self.even, self.with_epoch = rank, world_size, even, with_epoch
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def positions(self) -> np.ndarray:
        """This rank's positions for the current epoch, in order. (n_rank,) int64."""
        order = (
            np.random.default_rng([self.seed, self.epoch]).permutation(self.n)
            if self.shuffle
            else np.arange(self.n)
        )
        if self.even:
            order = order[: self.n - self.n % self.world_size]
        return order[self.rank :: self.world_size].astype(np.int64)

    def __iter__(self) -> Iterator[list[int] | list[tuple[int, int]]]:
        pos = self.positions().tolist()
        for start in range(0, len(pos), self.batch_size):
            batch = pos[start : start + self.batch_size]
            yield [(p, self.epoch) for p in batch] if self.with_epoch else batch

    def __len__(self) -> int:
        n_rank = len(self.positions())
        return -(-n_rank // self.batch_size)


class CacheDataModule(pl.LightningDataModule):
    """Train/val/test loaders over a cache's ``indices`` (dict part -> global sample indices).

    Batches come whole from :class:`CacheDataset` (one read per shard and field); targets stay in metres
    (the LightningModule standardises them). ``noise`` applies to val/test only, ``point_dropout`` (the
    fraction of training samples thinned, :class:`~prinet.preprocess.dataset.PointDropout`) and ``occlusion``
    (the fraction occluded, :class:`~prinet.preprocess.dataset.Occlusion`) to train only.
    """

    def __init__(
        self,
        cache_root: str | Path,
        indices: dict[str, np.ndarray],
        batch_size: int = 32,
        num_workers: int = 0,
        seed: int = 0,
        noise: NoiseConfig = NO_NOISE,
        point_dropout: float = 0.0,
        occlusion: float = 0.0,
    ) -> None:
        super().__init__()
        self.cache_root, self.indices = (
            str(cache_root),
            {k: np.asarray(v, np.int64) for k, v in indices.items()},
        )
        self.batch_size, self.num_workers, self.seed, self.noise = batch_size, num_workers, seed, noise
        self.point_dropout, self.occlusion = point_dropout, occlusion
        self.cache: Cache | None = None
        self.samplers: dict[str, EpochBatchSampler] = {}

    def setup(self, stage: str | None = None) -> None:
        if self.cache is None:
            self.cache = Cache(self.cache_root)

    def _rank(self) -> tuple[int, int]:
        trainer = self.trainer
        return (trainer.global_rank, trainer.world_size) if trainer is not None else (0, 1)

    def loader(self, part: str) -> DataLoader:
        """The DataLoader of ``part``: shuffled and evenly sharded for ``train``, in order for the others."""
        self.setup()
        idx = self.indices.get(part)
        if idx is None or len(idx) == 0:
            raise ValueError(f"{self.cache_root}: the {part} part of this run has no labelled samples")
        train = part == "train"
        noise = NoiseConfig() if train else self.noise
        dropout = PointDropout(self.point_dropout, self.seed) if train and self.point_dropout > 0 else None
        occlusion = Occlusion(self.occlusion, seed=self.seed) if train and self.occlusion > 0 else None
        rank, world = self._rank()
        sampler = EpochBatchSampler(
            len(idx),
            self.batch_size,
            self.seed,
            shuffle=train,
            rank=rank,
            world_size=world,
            even=train,
            with_epoch=dropout is not None or occlusion is not None,
        )
        self.samplers[part] = sampler
        workers = self.num_workers
        return DataLoader(
            CacheDataset(self.cache, idx, noise=noise, dropout=dropout, occlusion=occlusion),
            batch_sampler=sampler,
            collate_fn=collate_batches,
            num_workers=workers,
            persistent_workers=workers > 0 and train,
        )

    def train_dataloader(self) -> DataLoader:
        return self.loader("train")

    def val_dataloader(self) -> DataLoader:
        return self.loader("val")

    def test_dataloader(self) -> DataLoader:
        return self.loader("test")
