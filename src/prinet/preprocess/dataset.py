"""``CacheDataset``: a torch Dataset over a :class:`~prinet.preprocess.cache.Cache` that yields ``Batch``es.

Batches are read whole (``__getitems__``: one fancy-indexed read per shard and field, not one per sample)
and converted once, as the field table says (:data:`prinet.fields.FIELDS`): uint8 crops -> float in [0, 1],
float16 geometric tensors -> float32, counts -> int64. Use it with
``torch.utils.data.DataLoader(ds, batch_size=..., collate_fn=collate_batches)``.

Evaluation-time interference (paper Sec. V-D, Table II), seeded per sample so every run sees the same noise:
``mask_size_px`` occludes the image crops with a random square (side defined at 224-px crops, scaled to the
crop size); ``mask_ratio`` drops each LiDAR point of the depth view with that probability, re-splats the
geometric tensor from the points that are left and keeps only those in ``points`` / ``n_points``.

Training-time LiDAR signal loss (:class:`PointDropout`): a fraction of the samples lose their depth-view points
at a ratio drawn per sample and epoch, so a model sees thinned and empty depth views while it learns; training-time
occlusion (:class:`Occlusion`) does the same for the crops with the evaluation's squares. Their batches are lists
of ``(position, epoch)`` pairs (:class:`~prinet.train.data.EpochBatchSampler` with ``with_epoch``), so the draw
is a function of ``(seed, epoch, sample)`` only, in DataLoader workers too.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from prinet.config import from_dict
from prinet.fields import BATCH_FIELDS
from prinet.models.batch import Batch
from prinet.preprocess.cache import Cache
from prinet.preprocess.roi import occlusion_squares
from prinet.preprocess.sample import SampleConfig, depth_camera
from prinet.preprocess.splat import geometric_tensor


@dataclass(frozen=True)
class NoiseConfig:
    """Test-time interference: ``mask_size_px`` (0 = none; at 224 px), ``n_masks`` squares per crop,
    ``mask_ratio`` (probability of dropping each depth-view point), ``seed``."""

    mask_size_px: float = 0.0
    n_masks: int = 1
    mask_ratio: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mask_size_px < 0 or self.n_masks < 0:
            raise ValueError(f"NoiseConfig: mask_size_px and n_masks must be >= 0, found {self}")
        if not 0.0 <= self.mask_ratio <= 1.0:
            raise ValueError(
                f"NoiseConfig.mask_ratio: expected a probability in [0, 1], found {self.mask_ratio}"
            )

    @property
    def active(self) -> bool:
        return (self.mask_size_px > 0 and self.n_masks > 0) or self.mask_ratio > 0


@dataclass(frozen=True)
class PointDropout:
    """Training-time LiDAR signal loss: each sample, with probability ``fraction``, loses every depth-view point
    with probability ``r``, ``r = min(1, U(0, 1.25))`` drawn per sample and epoch (a fifth of the thinned
    samples lose every point). ``seed`` with the epoch and the sample index seeds the draw."""

    fraction: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.fraction <= 1.0:
            raise ValueError(f"PointDropout.fraction: expected a fraction in [0, 1], found {self.fraction}")

    def ratio(self, rng: np.random.Generator) -> float:
        """A sample's drop probability (0: untouched), drawn from ``rng``."""
        thinned, r = rng.random(2)
        return min(1.0, 1.25 * r) if thinned < self.fraction else 0.0


@dataclass(frozen=True)
class Occlusion:
    """Training-time image occlusion: each sample, with probability ``fraction``, gets one square per crop (as
    ``NoiseConfig.mask_size_px`` does) of side ``U(0, max_px)`` px at 224-px crops, drawn per sample and epoch."""

    fraction: float = 0.0
    max_px: float = 40.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.fraction <= 1.0 or self.max_px < 0:
            raise ValueError(f"Occlusion: expected a fraction in [0, 1] and max_px >= 0, found {self}")

    def side_px(self, rng: np.random.Generator) -> float:
        """A sample's square side at 224 px (0: untouched), drawn from ``rng``."""
        occluded, u = rng.random(2)
        return self.max_px * u if occluded < self.fraction else 0.0


class CacheDataset(Dataset):
    """Samples ``indices`` of ``cache`` (all by default) as model inputs; see the module docstring.

    ``items`` are positions into ``indices``, or ``(position, epoch)`` pairs when ``dropout`` or ``occlusion``
    is given.
    """

    def __init__(
        self,
        cache: Cache,
        indices: np.ndarray | None = None,
        noise: NoiseConfig = NoiseConfig(),
        dropout: PointDropout | None = None,
        occlusion: Occlusion | None = None,
    ):
        self.cache = cache
        self.indices = np.arange(len(cache)) if indices is None else np.asarray(indices, np.int64)
        if len(self.indices) and (self.indices.min() < 0 or self.indices.max() >= len(cache)):
            raise ValueError(f"CacheDataset: indices outside 0..{len(cache) - 1}")
        self.noise, self.dropout, self.occlusion = noise, dropout, occlusion
        self.sample_config = from_dict(SampleConfig, cache.config["sample"], f"{cache.root}/manifest.json")

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> Batch:
        return self.__getitems__([i])

    def __getitems__(self, items: list[int] | list[tuple[int, int]]) -> Batch:
        if self.dropout is None and self.occlusion is None:
            idx = self.indices[np.asarray(items, np.int64)]
        else:
            pos, epochs = np.asarray(items, np.int64).reshape(-1, 2).T
            idx = self.indices[pos]
        fields = self.cache.read(idx)
        if self.noise.active:
            self._apply_noise(idx, fields)
        if self.dropout is not None and self.dropout.fraction > 0:
            for row, (index, epoch) in enumerate(zip(idx.tolist(), epochs.tolist())):
                rng = np.random.default_rng([self.dropout.seed, epoch, index])
                ratio = self.dropout.ratio(rng)
                if ratio > 0:
                    self._drop_points(row, fields, rng, ratio)
        occluding = self.occlusion is not None and self.occlusion.fraction > 0
        if occluding:
            for row, (index, epoch) in enumerate(zip(idx.tolist(), epochs.tolist())):
                # a stream of its own (the trailing 1), apart from the point dropout's
                rng = np.random.default_rng([self.occlusion.seed, epoch, index, 1])
                side = self.occlusion.side_px(rng)
                if side > 0:
                    self._occlude(row, fields, rng, side, 1)
        # the training label; the cache indices only where the crops are as cached (a frozen image encoder's
        # output is per sample)
        extra = {"class_id": torch.from_numpy(fields["class_id"].astype(np.int64))}
        if self.noise.mask_size_px == 0 and not occluding:
            extra["index"] = torch.from_numpy(idx)
        return dataclasses.replace(batch_from_fields(fields), **extra)

    def _apply_noise(self, idx: np.ndarray, fields: dict[str, np.ndarray]) -> None:
        noise = self.noise
        for row, index in enumerate(idx):
            rng = np.random.default_rng([noise.seed, int(index)])
            if noise.mask_size_px > 0:
                self._occlude(row, fields, rng, noise.mask_size_px, noise.n_masks)
            if noise.mask_ratio > 0:
                self._drop_points(row, fields, rng, noise.mask_ratio)

    @staticmethod
    def _occlude(row: int, fields: dict[str, np.ndarray], rng: np.random.Generator, side_px: float, n: int):
        """Black out ``n`` random squares of side ``side_px`` (at 224 px) in each crop of batch row ``row``."""
        for name in ("left", "right"):
            img = fields[name][row]  # (3, H, W)
            img[:, occlusion_squares(img.shape[1:], side_px, n, rng)] = 0

    def _drop_points(self, row: int, fields: dict[str, np.ndarray], rng: np.random.Generator, ratio: float):
        """Drop each depth-view point of batch row ``row`` with probability ``ratio``; re-splat ``geo``."""
        cfg = self.sample_config
        n = int(fields["n_points"][row])
        kept = fields["points"][row, :n][rng.random(n) >= ratio]  # (M, 3)
        cam_v = depth_camera(
            self.cache.rectified_left, fields["view_px"][row].astype(np.float64), cfg.depth_hw
        )
        geo = geometric_tensor(kept, cam_v, cfg.geo, full_camera=self.cache.rectified_left)
        fields["geo"][row] = geo.tensor.astype(np.float16)
        # the point-cloud branch and the LiDAR baseline lose the same points
        fields["points"][row] = 0.0
        fields["points"][row, : len(kept)] = kept
        fields["n_points"][row] = len(kept)


def batch_from_fields(fields: dict[str, np.ndarray]) -> Batch:
    r"""The ``Batch`` of cache fields as stored (``(B, ...)`` arrays by field name; the edge builds them
    from fresh :class:`~prinet.preprocess.sample.Record`\ s, so its inputs are the cached ones)."""
    return Batch(**{f.name: _to_batch(f.batch, fields[f.name]) for f in BATCH_FIELDS})


def _to_batch(kind: str, arr: np.ndarray) -> torch.Tensor:
    """A cache field as the Batch holds it (``kind`` from the field table)."""
    if kind == "image":
        return torch.from_numpy(arr).float().div_(255.0)  # (B, 3, H, W) in [0, 1]
    if kind == "int":
        return torch.from_numpy(arr.astype(np.int64))
    return torch.from_numpy(arr if arr.dtype == np.float32 else arr.astype(np.float32))


def collate_batches(batches: list[Batch] | Batch) -> Batch:
    """``collate_fn`` for DataLoader: ``__getitems__`` already built the Batch."""
    if isinstance(batches, Batch):
        return batches
    if len(batches) == 1:
        return batches[0]
    raise ValueError("collate_batches: expected one Batch from CacheDataset.__getitems__")
