"""Shared by the bench scripts: a timer, a table printer and the JSON writer (bench/results/<name>.json)."""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def time_call(fn: Callable[[], object], min_time_s: float = 0.3, max_calls: int = 1000) -> float:
    """Median seconds per call over enough calls to fill ``min_time_s`` (one warm-up call first)."""
    fn()
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < max_calls and (time.perf_counter() - start < min_time_s or len(times) < 3):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2]


def time_interleaved(
    fns: dict[str, Callable[[], object]], min_time_s: float = 0.5, max_rounds: int = 2000
) -> dict:
    """Median seconds per call of each function, calling them in turn (round robin) so that load from
    other processes hits every contender alike; the ratios between them are then fair."""
    for fn in fns.values():
        fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    start = time.perf_counter()
    rounds = 0
    while rounds < max_rounds and (time.perf_counter() - start < min_time_s or rounds < 3):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
        rounds += 1
    return {k: sorted(v)[len(v) // 2] for k, v in times.items()}


def print_table(rows: list[dict], columns: list[str]) -> None:
    widths = {c: max(len(c), *(len(_fmt(r.get(c))) for r in rows)) for c in columns}
    print("  ".join(c.rjust(widths[c]) for c in columns))
    for r in rows:
        print("  ".join(_fmt(r.get(c)).rjust(widths[c]) for c in columns))


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


def write_results(name: str, payload: dict, folder: Path = RESULTS) -> Path:
    """Write ``<folder>/<name>.json`` (default ``bench/results/``) atomically, with the machine it ran on."""
    folder.mkdir(parents=True, exist_ok=True)
    payload = {"bench": name, "machine": {"cpus": os.cpu_count(), "platform": platform.platform()}, **payload}
    path = folder / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    os.replace(tmp, path)
    print(f"wrote {path}")
    return path
