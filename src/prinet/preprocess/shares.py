"""``prinet preprocess --shard I/N`` and ``--finalize``: one cache built by N independent processes.

For a cluster's array jobs (SLURM ``--array=1-N`` and the like): share ``I`` of ``N`` (1-based, "I of N")
preprocesses its sequences only, writes their shards into the common cache folder and then the record
``parts/part-I-of-N.json``; it never writes ``manifest.json``. Once every share has finished, ``--finalize``
checks the N records (present, one config hash, one N, each holding exactly the sequences its share owns, so
they are disjoint and cover the dataset), verifies every shard, and writes the manifest that a single run would
have written: the same shards in the same order, the same counts, so the two caches are identical.

Shares are assigned deterministically from the dataset listing and the config alone: sequences by paired frame
count, largest first (ties by key), each to the share with the fewest frames so far (ties to the lowest
index); every share computes the same assignment. Shards are named by sequence and position, so shares
never write the same file, and each removes only its own temporary folders; a rerun of a share reuses its
finished shards (it resumes like a single run).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import prinet
from prinet.config import config_hash
from prinet.preprocess.build import Job, finish_cache, plan_cache, reusable_shards, run_jobs
from prinet.preprocess.cache import PARTS, CacheConfig
from prinet.storage import read_versioned_json, write_json

log = logging.getLogger(__name__)

FORMAT = "prinet-cache-part"
VERSION = 1
_PART = re.compile(r"^part-(\d+)-of-(\d+)\.json$")


def part_name(index: int, count: int) -> str:
    """File name of share ``index`` of ``count``'s record (1-based): ``part-2-of-8.json``."""
    return f"part-{index}-of-{count}.json"


def check_share(index: int, count: int) -> None:
    if not (count >= 1 and 1 <= index <= count):
        raise ValueError(f"--shard {index}/{count}: expected I/N with 1 <= I <= N (1-based)")


def assign_sequences(frames: dict[str, int], count: int) -> list[list[str]]:
    """The sequence keys of each of ``count`` shares (list ``i`` is share ``i + 1``), balanced by the paired
    frame counts ``frames`` (key -> frames); within a share, keys keep the order of ``frames``."""
    if count > len(frames):
        raise ValueError(
            f"--shard .../{count}: the dataset has {len(frames)} sequence(s) and a share takes whole "
            f"sequences; use N <= {len(frames)}"
        )
    load = [0] * count
    owner: dict[str, int] = {}
    for key in sorted(frames, key=lambda k: (-frames[k], k)):
        share = min(range(count), key=lambda i: (load[i], i))
        owner[key] = share
        load[share] += frames[key]
    return [[k for k in frames if owner[k] == i] for i in range(count)]


def _plan_shares(jobs: list[Job], pairing: dict, count: int) -> list[list[str]]:
    frames = {key: 0 for key in pairing}  # every sequence, also one with no paired frame
    for job in jobs:
        frames[job.sequence] += job.stop - job.start
    return assign_sequences(frames, count)


def build_share(
    data_root: str | Path,
    out: str | Path,
    config: CacheConfig,
    share: tuple[int, int],
    workers: int = 2,
    strict: bool = False,
    skip_bad: bool = False,
    progress: bool = True,
) -> dict:
    """Preprocess share ``share = (I, N)`` (1-based) of ``data_root``'s sequences into ``out``; write and
    return its record ``parts/part-I-of-N.json``. ``manifest.json`` is left to :func:`finalize_cache`."""
    index, count = share
    check_share(index, count)
    data_root, out = Path(data_root), Path(out)
    _, jobs, pairing = plan_cache(data_root, out, config, workers, skip_bad)
    sequences = _plan_shares(jobs, pairing, count)[index - 1]
    mine = [j for j in jobs if j.sequence in set(sequences)]
    metas = run_jobs(data_root, out, config, mine, workers, strict, skip_bad, progress) if mine else {}
    record = {
        "format": FORMAT,
        "version": VERSION,
        "share": [index, count],
        "config_hash": config_hash(config),
        "prinet": prinet.__version__,
        "sequences": sequences,
        "shards": [{"name": j.name, "n": metas[j.name]["n"]} for j in mine],
        "samples": sum(metas[j.name]["n"] for j in mine),
        "paired_frames": sum(metas[j.name]["frames"] for j in mine),
    }
    (out / PARTS).mkdir(parents=True, exist_ok=True)
    write_json(out / PARTS / part_name(index, count), record)  # atomic, a name no other share writes
    return record


def finalize_cache(
    data_root: str | Path, out: str | Path, config: CacheConfig, skip_bad: bool = False
) -> dict:
    """Check the records of all N shares in ``out/parts`` and every shard, then write and return the manifest
    (the one a single :func:`~prinet.preprocess.build.build_cache` run writes). Does no preprocessing."""
    data_root, out = Path(data_root), Path(out)
    ds, jobs, pairing = plan_cache(data_root, out, config, 1, skip_bad)
    count, records = read_parts(out)
    expected = _plan_shares(jobs, pairing, count)
    want = config_hash(config)
    for index in range(1, count + 1):
        where = out / PARTS / part_name(index, count)
        rec = records[index]
        if rec.get("config_hash") != want:
            raise ValueError(
                f"{where}: made with config hash {rec.get('config_hash')}, --finalize asks for {want} "
                "(give --finalize the same --profile / --config / --detector options as the shares)"
            )
        if rec.get("share") != [index, count]:
            raise ValueError(f"{where}: records share {rec.get('share')}, its name says {[index, count]}")
        if rec.get("prinet") != prinet.__version__:
            raise ValueError(
                f"{where}: written by prinet {rec.get('prinet')}, this is prinet {prinet.__version__} "
                "(run every share and --finalize with one version)"
            )
        if rec.get("sequences") != expected[index - 1]:
            raise ValueError(
                f"{where}: holds sequences {_short(rec.get('sequences'))}, share {index}/{count} of {data_root} "
                f"is {_short(expected[index - 1])} (the dataset changed since; rerun that share)"
            )
    metas = reusable_shards(out, jobs, config)
    missing = [j for j in jobs if j.name not in metas]
    if missing:
        share_of = {key: i + 1 for i, keys in enumerate(expected) for key in keys}
        shares = sorted({share_of[j.sequence] for j in missing})
        raise ValueError(
            f"{out}: {len(missing)} shard(s) missing or damaged ({', '.join(j.name for j in missing[:3])}"
            f"{', ...' if len(missing) > 3 else ''}); rerun share(s) "
            f"{', '.join(f'{i}/{count}' for i in shares)}, then --finalize"
        )
    return finish_cache(ds, data_root, out, config, jobs, pairing, metas)


def read_parts(out: Path) -> tuple[int, dict[int, dict]]:
    """N and the record of each share 1..N in ``out/parts``; one error naming what is missing or mixed."""
    folder = out / PARTS
    found: dict[int, dict[int, Path]] = {}
    for path in sorted(folder.iterdir()) if folder.is_dir() else []:
        m = _PART.match(path.name)
        if m:
            found.setdefault(int(m.group(2)), {})[int(m.group(1))] = path
    if not found:
        raise ValueError(
            f"{folder}: no share records (part-I-of-N.json); run `prinet preprocess --shard I/N` for every "
            "share first"
        )
    if len(found) > 1:
        mixed = "; ".join(f"N = {n}: {', '.join(p.name for p in found[n].values())}" for n in sorted(found))
        raise ValueError(f"{folder}: records of several share counts ({mixed}); remove the stale ones")
    ((count, paths),) = found.items()
    extra = sorted(i for i in paths if i > count or i < 1)
    if extra:
        raise ValueError(f"{folder}: {paths[extra[0]].name} names a share outside 1..{count}")
    missing = [i for i in range(1, count + 1) if i not in paths]
    if missing:
        raise ValueError(
            f"{folder}: missing part(s) {', '.join(f'{i}/{count}' for i in missing)} of {count} "
            f"(found {', '.join(f'{i}/{count}' for i in sorted(paths))}); run "
            f"`prinet preprocess --shard {missing[0]}/{count}` ... first"
        )
    return count, {i: read_versioned_json(paths[i], FORMAT, VERSION) for i in range(1, count + 1)}


def _short(keys) -> str:
    keys = list(keys or [])
    return "[" + ", ".join(keys[:3]) + (f", ... ({len(keys)})" if len(keys) > 3 else "") + "]"


__all__ = ["assign_sequences", "build_share", "check_share", "finalize_cache", "part_name", "read_parts"]
