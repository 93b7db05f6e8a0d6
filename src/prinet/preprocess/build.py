"""``prinet preprocess``: dataset folder -> cache (pair, rectify, detect, crop, splat), parallel and resumable.

Work is cut into jobs of ``shard_size`` paired samples of one sequence; each job writes one shard
atomically (``prinet.preprocess.cache.write_shard``). Finished shards of an interrupted run are kept and
reused when their config hash matches and every field's header and file size are right (a damaged one is
rebuilt); the manifest is written last, so a cache with a manifest is whole. Before any work: the output
folder must be new, empty or a cache, and a shard's worth of samples per worker must fit in memory. A cache
that would hold no sample is an error naming the skip counts, and gets no manifest. The three steps
(:func:`plan_cache`, :func:`run_jobs` over some jobs, :func:`finish_cache`) are also what
:mod:`prinet.preprocess.shares` runs when N processes build one cache (``--shard I/N``, ``--finalize``).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import platform
import shutil
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

import prinet
from prinet.config import config_hash
from prinet.data.mmaud import Dataset, open_dataset
from prinet.interrupt import ignore_sigint, starting_workers
from prinet.preprocess.cache import (
    MANIFEST,
    PARTS,
    SHARDS,
    CacheConfig,
    cache_manifest,
    check_compatible,
    sample_bytes,
    shard_meta,
    shard_problem,
    write_manifest,
    write_shard,
)
from prinet.preprocess.sample import SKIP_REASONS, Record, SampleProcessor, Skip
from prinet.preprocess.splat import DROP_REASONS
from prinet.resources import check_memory, worker_count

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Job:
    split: str
    sequence: str  # key, "train/seq0001"
    index: int  # k-th shard of the sequence
    start: int
    stop: int

    @property
    def name(self) -> str:
        return f"{self.sequence.replace('/', '__')}__{self.index:05d}"


def plan_jobs(ds: Dataset, config: CacheConfig) -> tuple[list[Job], dict]:
    """Pair every sequence and cut it into jobs; also return the pairing counts per sequence."""
    jobs, pairing = [], {}
    for seq in ds.sequences():
        paired = seq.pair(config.pairing)
        n = paired.n_paired  # = len(seq.samples(config=config.pairing)), which the workers build
        pairing[seq.key] = paired.summary()
        for k, start in enumerate(range(0, n, config.shard_size)):
            jobs.append(Job(seq.split, seq.key, k, start, min(start + config.shard_size, n)))
    return jobs, pairing


# Per-worker state, built once by _init_worker (rectification maps and the detector are reused).
_WORKER: dict = {}


def _init_worker(data_root: str, out: str, config: CacheConfig, strict: bool, skip_bad: bool) -> None:
    cv2.setNumThreads(1)  # one process per core already
    ds = open_dataset(data_root, skip_bad=skip_bad)
    _WORKER.update(
        ds=ds,
        out=Path(out),
        config=config,
        strict=strict,
        paired={},
        processor=SampleProcessor(ds.calib, config.sample, config.detector),
    )


def _init_pool_worker(*init) -> None:
    ignore_sigint()
    _init_worker(*init)


def _run_job(job: Job) -> tuple[str, dict]:
    ds, config, paired = _WORKER["ds"], _WORKER["config"], _WORKER["paired"]
    if job.sequence not in paired:  # pair each sequence once per worker, not once per shard
        paired[job.sequence] = ds.sequence(job.sequence).samples(config=config.pairing)
    samples = paired[job.sequence][job.start : job.stop]
    records: list[Record] = []
    skipped: Counter = Counter()
    dropped: Counter = Counter()
    for sample in samples:
        out = _WORKER["processor"].process(sample)
        if isinstance(out, Skip):
            if _WORKER["strict"]:
                raise ValueError(f"{sample.sequence} @ {sample.t:.6f}: {out.reason} {out.detail}".strip())
            skipped[out.reason] += 1
            if out.detail:
                log.warning("skipped %s @ %.6f: %s", sample.sequence, sample.t, out.detail)
            continue
        dropped.update(out.dropped_points)
        records.append(out)
    meta = {
        "sequence": job.sequence,
        "split": job.split,
        "frames": len(samples),
        "config_hash": config_hash(config),
        "skipped": {r: skipped[r] for r in SKIP_REASONS},
        "points_dropped": {r: dropped[r] for r in DROP_REASONS},
        "empty_views": sum(r.n_points == 0 for r in records),
    }
    write_shard(_WORKER["out"], job.name, records, meta, config.sample)
    return job.name, {**meta, "n": len(records)}


def build_cache(
    data_root: str | Path,
    out: str | Path,
    config: CacheConfig,
    workers: int = 2,
    strict: bool = False,
    skip_bad: bool = False,
    progress: bool = True,
) -> dict:
    """Preprocess ``data_root`` into the cache folder ``out``; returns the manifest. See the module docstring."""
    data_root, out = Path(data_root), Path(out)
    ds, jobs, pairing = plan_cache(data_root, out, config, workers, skip_bad)
    metas = run_jobs(data_root, out, config, jobs, workers, strict, skip_bad, progress)
    return finish_cache(ds, data_root, out, config, jobs, pairing, metas)


def plan_cache(
    data_root: Path, out: Path, config: CacheConfig, workers: int, skip_bad: bool
) -> tuple[Dataset, list[Job], dict]:
    """Check the inputs before any work (``--workers``, the output folder, calib.yaml, the config hash of what
    ``out`` already holds) and plan every job of the dataset; also return the pairing counts per sequence."""
    if workers < 1:
        raise ValueError(f"--workers: expected >= 1, found {workers}")
    check_output_folder(out)
    ds = open_dataset(data_root, skip_bad=skip_bad)
    if ds.calib is None:
        raise ValueError(
            f"{data_root}: no calib.yaml at the dataset root (cameras and cam_from_lidar are needed)"
        )
    check_compatible(out, config)
    jobs, pairing = plan_jobs(ds, config)
    if not jobs:
        raise ValueError(f"{data_root}: no paired samples found (check `prinet inspect --data {data_root}`)")
    return ds, jobs, pairing


def run_jobs(
    data_root: Path,
    out: Path,
    config: CacheConfig,
    jobs: list[Job],
    workers: int,
    strict: bool,
    skip_bad: bool,
    progress: bool,
) -> dict[str, dict]:
    """Write the shard of every job in ``jobs`` that ``out`` does not already hold whole; return every job's
    shard meta. Only the temporary folders of these jobs are touched, so runs over disjoint jobs (the shares of
    ``--shard``) can write into one folder at the same time."""
    workers = min(worker_count(workers), len(jobs))
    largest = min(config.shard_size, max(j.stop - j.start for j in jobs))
    check_memory(
        2 * workers * largest * sample_bytes(config.sample),  # a shard's records, and a field stacked to save
        f"sample.roi.crop_hw {list(config.sample.roi.crop_hw)}, sample.depth_hw {list(config.sample.depth_hw)} "
        f"with shard_size {config.shard_size} ({workers} worker(s))",
        "lower the sizes, shard_size or --workers",
    )
    out.mkdir(parents=True, exist_ok=True)
    metas = reusable_shards(out, jobs, config)
    todo = [j for j in jobs if j.name not in metas]
    if metas:
        log.info("resuming: %d of %d shards already done (verified)", len(metas), len(jobs))
    init = (str(data_root), str(out), config, strict, skip_bad)
    bar = _progress(sum(j.stop - j.start for j in todo), progress)
    sizes = {j.name: j.stop - j.start for j in todo}
    if workers <= 1 or len(todo) <= 1:
        _init_worker(*init)
        results = map(_run_job, todo)
        pool = None
    else:
        with starting_workers():
            pool = mp.get_context("spawn").Pool(
                min(workers, len(todo)), initializer=_init_pool_worker, initargs=init
            )
        results = pool.imap_unordered(_run_job, todo)
    try:
        for name, meta in results:
            metas[name] = meta
            bar.update(sizes[name])
    finally:
        bar.close()
        if pool is not None:
            pool.terminate()
            pool.join()
        remove_partial_shards(out, jobs)  # of workers stopped mid-shard; finished shards stay for a rerun
    return metas


def finish_cache(
    ds: Dataset,
    data_root: Path,
    out: Path,
    config: CacheConfig,
    jobs: list[Job],
    pairing: dict,
    metas: dict[str, dict],
) -> dict:
    """Write and return the manifest of the cache whose shards (``metas``, one per job) are all in ``out``.
    A cache of no sample is an error naming the skip counts; its empty shards are removed."""
    shards = [
        {"name": j.name, "sequence": j.sequence, "split": j.split, "n": metas[j.name]["n"]} for j in jobs
    ]
    counts = _counts([metas[j.name] for j in jobs], pairing)
    # a kept sample may lack a point (the image still localises), but all of them is a broken LiDAR input
    all_empty = counts["samples"] > 0 and counts["empty_views"] == counts["samples"]
    if counts["samples"] == 0 or all_empty:
        if all_empty:
            dropped = ", ".join(f"{r} {n}" for r, n in counts["points_dropped"].items() if n) or "none"
            what = (
                f"all {counts['samples']} samples kept have an empty depth view (points dropped: {dropped}; "
                "check the clouds and cam_from_lidar)"
            )
        else:
            skipped = ", ".join(f"{r} {n}" for r, n in counts["skipped"].items() if n)
            hint = ""
            if config.detector.is_truth and counts["skipped"].get("no_detection_left"):
                hint = " (the truth detector reads the simulator's bbox/ folders; real data needs --detector onnx:PATH)"
            what = f"no sample kept of {counts['paired_frames']} paired frames (skipped: {skipped}){hint}"
        for job in jobs:  # empty shards: nothing worth keeping, nothing to reuse by mistake
            shutil.rmtree(out / SHARDS / job.name, ignore_errors=True)
        for folder in (out / SHARDS, out):
            if folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
        raise ValueError(f"{data_root}: {what}; no cache written to {out}")
    rectified = ds.calib.left.rectified
    versions = {
        "prinet": prinet.__version__,
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "python": platform.python_version(),
    }
    manifest = cache_manifest(
        config, rectified, ds.calib.left.rect_from_lidar, shards, counts, str(data_root.resolve()), versions
    )
    write_manifest(out, manifest)
    return manifest


def check_output_folder(out: Path) -> None:
    """Refuse an ``--out`` that is a file, or a non-empty folder that is not (the start of) a cache."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    if out.is_dir():
        foreign = sorted(p.name for p in out.iterdir() if p.name not in (MANIFEST, SHARDS, PARTS))
        if foreign:
            raise ValueError(
                f"--out {out}: not empty and not a prinet cache (holds {', '.join(foreign[:3])}"
                f"{', ...' if len(foreign) > 3 else ''}); give a new or empty folder"
            )


def remove_partial_shards(out: Path, jobs: list[Job]) -> None:
    """Remove the temporary folders of ``jobs``' shards whose writer was stopped (they are never read); those
    of other jobs may belong to a share running beside this one."""
    for job in jobs:
        for tmp in (out / SHARDS).glob(f".tmp-{job.name}-*"):
            shutil.rmtree(tmp, ignore_errors=True)


def reusable_shards(out: Path, jobs: list[Job], config: CacheConfig) -> dict[str, dict]:
    """The metas of the finished shards of ``jobs`` that can be reused: same config hash, and every field
    whole (header and size, :func:`~prinet.preprocess.cache.shard_problem`). A damaged shard is named and
    rebuilt."""
    want = config_hash(config)
    remove_partial_shards(out, jobs)
    metas = {}
    for job in jobs:
        meta = shard_meta(out, job.name)
        if meta is None or meta.get("config_hash") != want:
            continue
        problem = shard_problem(out, job.name, int(meta.get("n", -1)), config.sample)
        if problem:
            log.warning("shard %s is damaged (%s): rebuilding it", job.name, problem)
            continue
        metas[job.name] = meta
    return metas


def _counts(metas: list[dict], pairing: dict) -> dict:
    skipped, dropped, frames = Counter(), Counter(), 0
    per_sequence: Counter = Counter()
    for m in metas:
        skipped.update(m["skipped"])
        dropped.update(m["points_dropped"])
        frames += m["frames"]
        per_sequence[m["sequence"]] += m["n"]
    return {
        "samples": sum(m["n"] for m in metas),
        "paired_frames": frames,
        "skipped": {r: skipped[r] for r in SKIP_REASONS},
        "points_dropped": {r: dropped[r] for r in DROP_REASONS},
        "empty_views": sum(m.get("empty_views", 0) for m in metas),
        "per_sequence": dict(per_sequence),
        "pairing": pairing,
    }


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc="preprocess", unit="frame", disable=not enabled, dynamic_ncols=True)
