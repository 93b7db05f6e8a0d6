"""data-volume (paper Fig. 5): the bytes each stage of PRI-Net holds over the test set, and the reductions.

Usage (what ``prinet experiment data-volume`` calls)::

    from prinet.experiments.volume import measure_volume
    from prinet.plots import plot_data_volume

    metrics = measure_volume(data_dir, cache_dir, run_dir=None, k=32, test=None)   # JSON-ready dict
    plot_data_volume(metrics, "data_volume.png")                                   # from that dict only

``measure_volume(data_dir, cache_dir, run_dir=None, k=None, test=None) -> dict``

- ``data_dir``: the raw dataset (MMAUD layout) the cache was built from; ``None`` takes the cache
  manifest's ``source``.
- ``cache_dir``: the cache (its test samples are the frames counted; a frame that preprocessing skipped is
  not counted, since it never reaches the network).
- ``run_dir``: a PRI-Net run (``prinet``, ``prinet_mlp``, ``prinet_pointnet``); it gives ``k`` (its
  ``latent_dim``) and the test split. ``None``: ``k`` is the argument (default 32, the paper's) and the
  test split is the default :class:`~prinet.data.splits.SplitConfig`'s (the paper's 8:2 by sequence). No
  model is built or run: no stage needs one (below).
- ``k``: the latent width; with a run it must be the run's or ``None``.
- ``test``: sample indices into the cache, or a :class:`~prinet.data.splits.RunSplit` (its test part);
  ``None``: the run's, else the default split's.

Stages, per frame and summed over the test frames (``how`` says which way each was obtained):

- ``raw_images``: the stereo PNG files as stored (``os.path.getsize``); counted
- ``images_decoded``: the same images decoded, (H, 2W, 3) uint8 (from each PNG header); counted
- ``raw_clouds``: the cloud files of the cache's ``sample.lidars`` (``os.path.getsize``); counted
- ``crops``: left + right ROI crops, (2, 3, Hc, Wc) uint8 (the cache's field shapes); arithmetic
- ``geo_stored`` / ``geo_f32``: the geometric tensor (C, Hd, Wd) as cached (float16) and as the network
  consumes it (float32); arithmetic
- ``x_n``: the fused feature x^n = [x~^c; x~^l] of eq. (10), 2 x d float32 with d = 128; arithmetic
- ``z``: the latent, k float32; arithmetic
- ``wire_f32`` / ``wire_f16`` / ``wire_i8``: request bytes on the wire
  (:func:`prinet.deploy.codec.encode_request`); measured

Each stage: ``name``, ``label``, ``bytes_total``, ``bytes_per_frame``, ``dtype``, ``shape`` (per frame, or
None), ``how``, ``note``. Wire bytes are ``len`` of real request messages, one per test frame, numbered 0..
as the edge numbers them, with the frame's timestamp and box; a request's length depends on the sequence
number's msgpack width and on k and the dtype, never on the values of z or y_img (fixed-width fields), so a
seeded stand-in z and a zero y_img are sent. ``reductions``: ``fraction = 1 - to / from`` and ``fold = from / to`` along the chain raw
-> network input -> x^n -> z -> wire, plus raw images -> crops, raw clouds -> geometric tensor and raw ->
z. ``paper``: the paper's printed values (its full MMAUD test set: not comparable to ours in size).
"""

from __future__ import annotations

import os
import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from prinet.config import from_dict
from prinet.data.frames import IMAGE
from prinet.data.mmaud import open_dataset
from prinet.data.pairing import PairingConfig
from prinet.data.splits import RunSplit, SplitConfig
from prinet.deploy.codec import DTYPES, encode_request
from prinet.models.encoders import D_FEATURE
from prinet.preprocess.cache import Cache

FORMAT, VERSION = "prinet-data-volume", 1
PAPER_K = 32
BOTTLENECK_MODELS = ("prinet", "prinet_mlp", "prinet_pointnet")
#: Section V-E of the paper, as printed (GB, MB, KB read as 10^9, 10^6, 10^3 bytes; the paper does not say).
PAPER = {
    "note": "the paper's full MMAUD test set (section V-E); GB/MB/KB read as 1e9/1e6/1e3 bytes",
    "k": PAPER_K,
    "bytes_total": {"raw_images": 22.5e9, "raw_clouds": 209e6, "x_n": 204.5e3, "z": 25.55e3},
    "x_n_to_z_fraction": 0.875,
    "raw_to_z_fold": 4.4e5,
}
#: (from stages, to stages): the reductions reported, each side the sum of its stages.
REDUCTIONS = (
    (("raw_images",), ("crops",)),
    (("raw_clouds",), ("geo_stored",)),
    (("raw_images", "raw_clouds"), ("crops", "geo_f32")),
    (("crops", "geo_f32"), ("x_n",)),
    (("x_n",), ("z",)),
    (("z",), ("wire_f32",)),
    (("z",), ("wire_f16",)),
    (("z",), ("wire_i8",)),
    (("raw_images", "raw_clouds"), ("z",)),
)
_PNG = b"\x89PNG\r\n\x1a\n"


def latent_bytes(k: int) -> int:
    """Bytes of the float32 latent z (k,): ``4 k``."""
    return int(k) * np.dtype(np.float32).itemsize


def fused_bytes(d: int = D_FEATURE) -> int:
    """Bytes of the float32 fused feature x^n (2d,) of eq. (10): ``2 x d x 4``."""
    return 2 * int(d) * np.dtype(np.float32).itemsize


def png_shape(path: str | Path) -> tuple[int, int, int]:
    """(H, W, 3): what ``cv2.IMREAD_COLOR`` decodes the PNG ``path`` to, from its IHDR header."""
    with open(path, "rb") as fh:
        head = fh.read(24)
    if len(head) < 24 or head[:8] != _PNG or head[12:16] != b"IHDR":
        raise ValueError(f"{path}: not a PNG file (no IHDR header)")
    width, height = struct.unpack(">II", head[16:24])
    return int(height), int(width), 3


def request_bytes(k: int, dtype: str, seqs: np.ndarray, t: np.ndarray, box: np.ndarray) -> np.ndarray:
    """``len(encode_request(...))`` of one request per frame: sequence numbers ``seqs`` (N,), times ``t``
    (N,), boxes ``box`` (N, 2), a seeded stand-in z (k,). Shapes: -> (N,) int64."""
    z = np.random.default_rng(0).standard_normal(k).astype(np.float32)
    y_img = np.zeros(3, np.float32)
    return np.array(
        [len(encode_request(int(s), float(ti), z, y_img, b, dtype)) for s, ti, b in zip(seqs, t, box)],
        np.int64,
    )


def _stage(name, label, per_frame, total, dtype, shape, how, note="") -> dict:
    return {
        "name": name,
        "label": label,
        "bytes_total": int(total),
        "bytes_per_frame": float(per_frame),
        "dtype": dtype,
        "shape": list(shape) if shape is not None else None,
        "how": how,
        "note": note,
    }


def _from_run(run_dir: Path, k: int | None) -> tuple[int, RunSplit, str]:
    from prinet.train.records import read_run_record

    record = read_run_record(run_dir)
    if record.model.name not in BOTTLENECK_MODELS:
        raise ValueError(
            f"{run_dir}: a {record.model.name} run has no bottleneck latent z; give a run of "
            f"{', '.join(BOTTLENECK_MODELS)}"
        )
    run_k = record.model.config.latent_dim
    if k is not None and k != run_k:
        raise ValueError(f"k: {k} given, but the run {run_dir} was trained with latent_dim {run_k}")
    return run_k, record.split, record.model.name


def _test_indices(cache: Cache, test, split: RunSplit | None) -> tuple[np.ndarray, str]:
    from prinet.train.data import part_indices, plan_split

    if test is None and split is not None:
        return part_indices(cache, split, "test"), "the run's test split"
    if test is None:
        return part_indices(cache, plan_split(cache, SplitConfig()), "test"), "the default split (8:2)"
    if isinstance(test, RunSplit):
        return part_indices(cache, test, "test"), "the given split's test part"
    idx = np.asarray(test)
    if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"test: expected (N,) integer sample indices, found shape {idx.shape} {idx.dtype}")
    try:
        cache.locate(idx)
    except IndexError as exc:  # a usage error like any other bad input: one line
        raise ValueError(f"test: {exc}") from None
    return idx.astype(np.int64), "the given sample indices"


def _raw_files(data_dir: Path, cache: Cache, idx: np.ndarray) -> tuple[list[Path], list[Path]]:
    """The image file and the cloud files (of ``sample.lidars``) of each test sample, found by its sequence
    and timestamp among the dataset's paired samples (paired as the cache was)."""
    ds = open_dataset(data_dir)
    pairing = from_dict(PairingConfig, cache.config["pairing"], f"{cache.root}/manifest.json: pairing")
    lidars = tuple(cache.config["sample"]["lidars"])
    by_seq: dict[str, dict[float, object]] = {}
    images, clouds = [], []
    for i in idx:
        key, t = str(cache.sequences[i]), float(cache.t[i])
        if key not in by_seq:
            by_seq[key] = {s.t: s for s in ds.sequence(key).samples(config=pairing)}
        sample = by_seq[key].get(t)
        if sample is None:
            raise ValueError(
                f"{data_dir}: no paired frame of {key} at t = {t:.6f} (cache {cache.root} sample {int(i)}); "
                "give the dataset the cache was built from"
            )
        images.append(sample.frames[IMAGE].path)
        clouds += [sample.frames[m].path for m in lidars if sample.has(m)]
    return images, clouds


def measure_volume(
    data_dir: str | Path | None,
    cache_dir: str | Path,
    run_dir: str | Path | None = None,
    k: int | None = None,
    test: Sequence[int] | np.ndarray | RunSplit | None = None,
) -> dict:
    """Bytes per stage over the test frames and the reductions between stages; see the module docstring."""
    cache = Cache(cache_dir)
    split, model = None, None
    if run_dir is not None:
        k, split, model = _from_run(Path(run_dir), k)
    k = PAPER_K if k is None else int(k)
    if k < 1:
        raise ValueError(f"k: expected >= 1, found {k}")
    idx, test_from = _test_indices(cache, test, split)
    n = len(idx)
    if n == 0:
        raise ValueError(f"{cache.root}: no test sample ({test_from}); nothing to measure")
    if data_dir is None:  # the folder the cache was built from, which Fig. 5's raw stages read
        data_dir = Path(cache.manifest["source"])
        if not data_dir.is_dir():
            raise ValueError(
                f"{cache.root}: the cache was built from {data_dir}, which is not a folder here; data volume "
                "measures the raw files, so it needs them where the manifest's 'source' says"
            )
    images, clouds = _raw_files(data_dir, cache, idx)
    img_bytes = sum(os.path.getsize(p) for p in images)
    shapes = [png_shape(p) for p in images]
    decoded = sum(int(np.prod(shape)) for shape in shapes)
    cloud_bytes = sum(os.path.getsize(p) for p in clouds)
    (c, hc, wc), crop_dtype = cache.fields["left"]
    crop = 2 * c * hc * wc * np.dtype(crop_dtype).itemsize
    geo_shape, geo_dtype = cache.fields["geo"]
    geo_stored = int(np.prod(geo_shape)) * np.dtype(geo_dtype).itemsize
    geo_f32 = int(np.prod(geo_shape)) * np.dtype(np.float32).itemsize
    lidars = ", ".join(cache.config["sample"]["lidars"])
    stages = [
        _stage(
            "raw_images", "raw stereo images (PNG files)", img_bytes / n, img_bytes, "png", None, "counted"
        ),
        _stage(
            "images_decoded",
            "raw images decoded (uint8)",
            decoded / n,
            decoded,
            "uint8",
            shapes[0] if len(set(shapes)) == 1 else None,
            "counted",
            "(H, 2W, 3) from each PNG header (shape: when all are alike)",
        ),
        _stage(
            "raw_clouds",
            f"raw point clouds ({lidars} files)",
            cloud_bytes / n,
            cloud_bytes,
            "npy",
            None,
            "counted",
        ),
        _stage("crops", "ROI crops, left + right", crop, crop * n, crop_dtype, (2, c, hc, wc), "arithmetic"),
        _stage(
            "geo_stored",
            "geometric tensor (cached)",
            geo_stored,
            geo_stored * n,
            geo_dtype,
            geo_shape,
            "arithmetic",
        ),
        _stage(
            "geo_f32",
            "geometric tensor (network input)",
            geo_f32,
            geo_f32 * n,
            "float32",
            geo_shape,
            "arithmetic",
        ),
        _stage(
            "x_n",
            "fused feature x^n",
            fused_bytes(),
            fused_bytes() * n,
            "float32",
            (2 * D_FEATURE,),
            "arithmetic",
        ),
        _stage(
            "z", f"latent z (k = {k})", latent_bytes(k), latent_bytes(k) * n, "float32", (k,), "arithmetic"
        ),
    ]
    box = cache.read(idx, ("bbox",))["bbox"][:, 4:6]
    for dtype in DTYPES:
        sizes = request_bytes(k, dtype, np.arange(n), cache.t[idx], box)
        stages.append(
            _stage(
                f"wire_{dtype}",
                f"request on the wire ({dtype})",
                sizes.mean(),
                sizes.sum(),
                dtype,
                (k,),
                "measured",
                f"len(encode_request); {int(sizes.min())}..{int(sizes.max())} bytes per frame",
            )
        )
    return {
        "format": FORMAT,
        "version": VERSION,
        "k": k,
        "model": model,
        "frames": n,
        "test": {"from": test_from, "sequences": sorted(set(cache.sequences[idx].astype(str).tolist()))},
        "data": str(data_dir),
        "cache": str(cache.root),
        "run": None if run_dir is None else str(run_dir),
        "stages": stages,
        "reductions": reductions(stages),
        "paper": PAPER,
    }


def reductions(stages: list[dict]) -> list[dict]:
    """The :data:`REDUCTIONS` of ``stages`` (totals): ``fraction = 1 - to / from``, ``fold = from / to``."""
    total = {s["name"]: s["bytes_total"] for s in stages}
    out = []
    for src, dst in REDUCTIONS:
        a, b = sum(total[s] for s in src), sum(total[s] for s in dst)
        out.append(
            {"from": list(src), "to": list(dst), "fraction": 1.0 - b / a, "fold": a / b if b else None}
        )
    return out


__all__ = ["PAPER", "fused_bytes", "latent_bytes", "measure_volume", "reductions", "request_bytes"]
