"""The training cache: shards of preprocessed samples plus ``manifest.json``, and a memory-mapped Dataset.

Layout of a cache directory::

    manifest.json                 format, version, config + hash, counts, fields, shards (written last)
    shards/<name>/<field>.npy     one .npy per field; <name> = <split>__<sequence>__<k>
    shards/<name>/meta.json       that shard's sample count and skip counts (its completion marker)
    parts/part-I-of-N.json        only in a cache built by shares (``--shard I/N``): what share I wrote

A shard is written into a temporary folder and renamed into place, so an interrupted run leaves only
complete shards, and a rerun reuses them. A cache whose manifest (or shards) came from another config is
refused with a message naming both hashes. ``prinet.preprocess.build`` writes caches; this module reads them.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prinet.config import config_hash, to_dict
from prinet.data.calib import read_calib
from prinet.data.pairing import PairingConfig
from prinet.fields import FIELD_NAMES, InputSizes, field_shapes
from prinet.geometry.camera import PinholeCamera
from prinet.geometry.se3 import check_pose
from prinet.preprocess.detect import DetectorChoice
from prinet.preprocess.sample import Record, SampleConfig
from prinet.storage import FormatError, read_json, read_versioned_json, write_json

FORMAT = "prinet-cache"
VERSION = 1
MANIFEST = "manifest.json"
SHARDS = "shards"
PARTS = "parts"  # the records of `prinet preprocess --shard I/N` (prinet.preprocess.shares)


def fields_of(config: SampleConfig) -> dict[str, tuple[tuple[int, ...], str]]:
    """Per-sample shape and dtype of every cache field under ``config`` (the table in ``prinet.fields``)."""
    return field_shapes(input_sizes(config))


def input_sizes(config: SampleConfig) -> InputSizes:
    """The sizes ``config`` writes its fields at, which the model trained on the cache takes as input."""
    return InputSizes(
        tuple(config.roi.crop_hw), tuple(config.depth_hw), len(config.geo.channels), config.max_points
    )


@dataclass(frozen=True)
class CacheConfig:
    """Everything that determines a cache's content (its hash names the cache).

    ``sample``: per-sample preprocessing; ``detector``: which detector finds the boxes (and its settings);
    ``pairing``: how frames are paired into samples (the gate); ``shard_size``: samples per shard (also the
    unit of resumption and of parallel work). The ``quick`` / ``paper`` caches are in :mod:`prinet.profiles`.
    """

    sample: SampleConfig = SampleConfig()
    detector: DetectorChoice = DetectorChoice()
    pairing: PairingConfig = PairingConfig()
    shard_size: int = 256

    def __post_init__(self) -> None:
        if self.shard_size < 1:
            raise ValueError(f"CacheConfig.shard_size: expected >= 1, found {self.shard_size}")


def write_shard(root: Path, name: str, records: list[Record], meta: dict, config: SampleConfig) -> None:
    """Write one shard atomically: every field into a temporary folder, ``meta.json`` last, then rename."""
    shards = root / SHARDS
    shards.mkdir(parents=True, exist_ok=True)
    final = shards / name
    tmp = shards / f".tmp-{name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    for field_name, (shape, dtype) in fields_of(config).items():
        data = np.empty((len(records), *shape), dtype)
        for i, rec in enumerate(records):
            data[i] = getattr(rec, field_name)
        np.save(tmp / f"{field_name}.npy", data)
    write_json(tmp / "meta.json", {**meta, "n": len(records)})
    if final.exists():  # an incomplete leftover of an older run (no meta.json): replace it
        shutil.rmtree(final)
    os.replace(tmp, final)


def npy_problem(path: Path, shape: tuple[int, ...], dtype: str) -> str | None:
    """What is wrong with the ``.npy`` file ``path`` against the expected array (None: nothing), from its header
    and its size (a truncated file, another shape or dtype, not a .npy file), without reading the data."""
    try:
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            read_header = (
                np.lib.format.read_array_header_1_0
                if version == (1, 0)
                else np.lib.format.read_array_header_2_0
            )
            found_shape, fortran, found_dtype = read_header(fh)
            offset = fh.tell()
    except FileNotFoundError:
        return "missing"
    except (OSError, ValueError) as exc:
        return f"not a readable .npy file ({exc})"
    if found_shape != tuple(shape) or found_dtype != np.dtype(dtype) or fortran:
        return f"expected {tuple(shape)} {dtype}, found {found_shape} {found_dtype}"
    size, want = path.stat().st_size, offset + int(np.prod(shape)) * np.dtype(dtype).itemsize
    if size != want:
        return f"{'truncated' if size < want else 'oversized'}: {size} bytes, expected {want}"
    return None


def shard_problem(root: Path, name: str, n: int, config: SampleConfig) -> str | None:
    """The first damaged field of complete shard ``name`` of ``n`` samples (``"left.npy: truncated ..."``)."""
    for field_name, (shape, dtype) in fields_of(config).items():
        problem = npy_problem(root / SHARDS / name / f"{field_name}.npy", (n, *shape), dtype)
        if problem:
            return f"{field_name}.npy: {problem}"
    return None


def sample_bytes(config: SampleConfig) -> int:
    """Bytes one sample's fields take (in memory while its shard is built, on disk in the cache)."""
    return sum(int(np.prod(shape)) * np.dtype(dtype).itemsize for shape, dtype in fields_of(config).values())


def shard_meta(root: Path, name: str) -> dict | None:
    """The meta of a complete shard, or None when absent or incomplete."""
    path = root / SHARDS / name / "meta.json"
    if not path.is_file():
        return None
    try:
        return read_json(path)
    except FormatError:
        return None


def write_manifest(root: Path, manifest: dict) -> None:
    write_json(root / MANIFEST, manifest)


def check_compatible(root: Path, config: CacheConfig) -> None:
    """Refuse to add to a cache made with a different config (hash in manifest or in any shard)."""
    want = config_hash(config)
    found = None
    if (root / MANIFEST).is_file():
        found = _read_manifest(root).get("config_hash")
    elif (root / SHARDS).is_dir():
        for shard in sorted((root / SHARDS).iterdir()):
            meta = shard_meta(root, shard.name)
            if meta is not None:
                found = meta.get("config_hash")
                break
    if found is not None and found != want:
        raise ValueError(
            f"{root}: cache was made with config hash {found}, this run asks for {want}; "
            "use another --out folder (or delete this one)"
        )


def _read_manifest(root: Path) -> dict:
    if not (root / MANIFEST).is_file():
        raise FormatError(f"{root}: not a prinet cache (no {MANIFEST}; run `prinet preprocess` first)")
    return read_versioned_json(root / MANIFEST, FORMAT, VERSION)


class Cache:
    """A finished cache, memory-mapped: ``len(cache)`` samples over its shards, in manifest order.

    ``sequences`` (N,) str and ``splits`` (N,) str name each sample's flight; ``target`` (N, 3) float32 and
    ``t`` (N,) float64 are loaded; image and depth fields stay on disk until indexed.
    """

    def __init__(self, root: str | Path, expect_hash: str | None = None):
        self.root = Path(root)
        self.manifest = _read_manifest(self.root)
        if expect_hash is not None and self.manifest["config_hash"] != expect_hash:
            raise ValueError(
                f"{self.root}: cache config hash {self.manifest['config_hash']} does not match the requested "
                f"{expect_hash}"
            )
        self.fields = {k: (tuple(v["shape"]), v["dtype"]) for k, v in self.manifest["fields"].items()}
        if tuple(self.fields) != FIELD_NAMES:
            raise FormatError(
                f"{self.root}/{MANIFEST}: fields {list(self.fields)} are not those of this prinet's field table "
                f"{list(FIELD_NAMES)} (a cache of another version; preprocess it again)"
            )
        self.channels = tuple(self.manifest["channels"])
        self.rectified_left = PinholeCamera.from_dict(
            self.manifest["rectified_left"], f"{self.root}/{MANIFEST}"
        )
        self.rect_from_lidar = self._rect_from_lidar()
        self._shards = []
        seqs, splits = [], []
        for shard in self.manifest["shards"]:
            folder = self.root / SHARDS / shard["name"]
            arrays = {}
            for name, (shape, dtype) in self.fields.items():
                path = folder / f"{name}.npy"
                problem = npy_problem(path, (shard["n"], *shape), dtype)
                if problem:
                    raise ValueError(
                        f"{path}: shard {shard['name']}, field {name}: {problem} (rerun `prinet preprocess` "
                        "with the same --out to rebuild it)"
                    )
                arrays[name] = np.load(path, mmap_mode="r", allow_pickle=False)
            self._shards.append(arrays)
            seqs += [shard["sequence"]] * shard["n"]
            splits += [shard["split"]] * shard["n"]
        self.sequences = np.array(seqs, dtype=object)
        self.splits = np.array(splits, dtype=object)
        sizes = [s["n"] for s in self.manifest["shards"]]
        self._starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.target = self.column("target")
        self.t = self.column("t")

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _rect_from_lidar(self) -> np.ndarray:
        """``rect_from_lidar`` (4, 4) from the manifest; caches written before it was recorded there read it
        from the source dataset's ``calib.yaml``."""
        where = f"{self.root}/{MANIFEST}"
        if "rect_from_lidar" in self.manifest:
            return check_pose(
                np.asarray(self.manifest["rect_from_lidar"], np.float64), f"{where}: rect_from_lidar"
            )
        calib = Path(self.manifest.get("source", "")) / "calib.yaml"
        if not calib.is_file():
            raise ValueError(
                f"{where}: no rect_from_lidar, and the source calibration {calib} is missing "
                "(rebuild the cache with this version)"
            )
        return read_calib(calib).left.rect_from_lidar

    @property
    def config(self) -> dict:
        return self.manifest["config"]

    def locate(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Shard and row within it of each global index. Shapes: (N,) -> (N,) int64, (N,) int64."""
        idx = np.asarray(indices, np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(
                f"cache index out of range 0..{len(self) - 1}: {idx[(idx < 0) | (idx >= len(self))][:3]}"
            )
        shard = np.searchsorted(self._starts, idx, side="right") - 1
        return shard, idx - self._starts[shard]

    def read(self, indices: np.ndarray, fields: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """The ``fields`` (default: every field) of the samples ``indices``, in that order: one fancy-indexed
        read per shard and field."""
        names = tuple(self.fields) if fields is None else tuple(fields)
        unknown = [n for n in names if n not in self.fields]
        if unknown:
            raise ValueError(f"{self.root}: no field {unknown[0]!r} (fields: {', '.join(self.fields)})")
        shard, local = self.locate(indices)
        out = {name: np.empty((len(shard), *self.fields[name][0]), self.fields[name][1]) for name in names}
        for k in np.unique(shard):
            rows = np.flatnonzero(shard == k)
            for name in names:
                out[name][rows] = self._shards[k][name][local[rows]]
        return out

    def record(self, index: int) -> dict[str, np.ndarray]:
        """Every field of sample ``index``."""
        return {name: value[0] for name, value in self.read(np.array([index])).items()}

    def column(self, name: str) -> np.ndarray:
        """One field for all samples, concatenated in memory (use for small fields)."""
        if name not in self.fields:
            raise ValueError(f"{self.root}: no field {name!r} (fields: {', '.join(self.fields)})")
        shape, dtype = self.fields[name]
        parts = [np.asarray(s[name]) for s in self._shards]
        return np.concatenate(parts) if parts else np.zeros((0, *shape), dtype)


def cache_manifest(
    config: CacheConfig,
    rectified_left: PinholeCamera,
    rect_from_lidar: np.ndarray,
    shards: list[dict],
    counts: dict,
    source: str,
    versions: dict,
) -> dict:
    """The manifest.json payload of a finished cache (``rect_from_lidar``: the rectified left camera's pose,
    which takes the cached rect-frame points back to the LiDAR frame)."""
    fields = fields_of(config.sample)
    return {
        "format": FORMAT,
        "version": VERSION,
        "config": to_dict(config),
        "config_hash": config_hash(config),
        "source": source,
        "rectified_left": rectified_left.to_dict(),
        "rect_from_lidar": np.asarray(rect_from_lidar, np.float64).tolist(),
        "channels": list(config.sample.geo.channels),
        "fields": {k: {"shape": list(s), "dtype": d} for k, (s, d) in fields.items()},
        "counts": counts,
        "shards": shards,
        "versions": versions,
    }
