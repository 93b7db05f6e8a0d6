"""Simulator throughput: paired frames per minute of the ``quick`` scenario, disk per frame, memory vs length.

    .venv/bin/python bench/simulate.py [--scenario quick] [--sequences 2] [--workers 2] [--duration 30]
                                       [--short 24] [--short-duration 6]

Runs the scenario in the same process tree: a baseline with one worker on one sequence, then ``--workers``
processes on ``--sequences`` sequences (the 2-core setting of the issue's bar: >= 1000 paired frames per
minute). Then many short flights as ``prinet demo`` simulates them (``--short`` x ``--short-duration`` s,
cameras at 10 Hz, labels at 5 Hz): one worker building every flight's set-up afresh (what each flight did
before the SetupCache) against one sharing a SetupCache (``simulate``'s path), alternating flight by flight,
then ``simulate`` with ``--workers`` processes. CPU time counts the workers too ("cores": CPU / wall).
"Paired" counts ground-truth times that pair with an image and an Avia frame within 50 ms (``prinet
inspect``'s figure); image pairs (stereo PNGs) are counted too, as the demo's labels come at 5 Hz only.
Also measures the peak memory of one sequence at two durations in fresh processes (streaming: it must not
grow with length), and of a worker's process over 3 short flights sharing a SetupCache (its beams kept).
Prints a table, writes bench/results/simulate.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from prinet.data.calib import write_calib
from prinet.data.mmaud import open_dataset
from prinet.data.sim.setup_cache import SetupCache
from prinet.data.sim.simulator import load_scenario, simulate, simulate_sequence
from prinet.demodata import CAMERA_HZ, LABEL_HZ

RESULTS = Path(__file__).resolve().parent / "results"

# Peak RSS from /proc's VmHWM: ru_maxrss survives exec, so a child forked from this (large) process would
# report at least this process's size. argv: scenario, duration, flights (> 1: one SetupCache, as a worker).
_MEM_SNIPPET = """
import dataclasses, resource, sys, tempfile
from prinet.data.sim.setup_cache import SetupCache
from prinet.data.sim.simulator import load_scenario, simulate_sequence
cfg = dataclasses.replace(load_scenario(sys.argv[1]), duration_s=float(sys.argv[2]))
flights = int(sys.argv[3])
cache = SetupCache() if flights > 1 else None
with tempfile.TemporaryDirectory() as d:
    for i in range(flights):
        simulate_sequence(cfg, i, 0, d, cache=cache)
try:
    status = open("/proc/self/status").read()
    print(int(next(line.split()[1] for line in status.splitlines() if line.startswith("VmHWM:"))))
except OSError:
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that have ended (a pool's workers, once joined)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _summarise(cfg, d: str, sequences: int, workers: int, wall: float, cpu: float) -> dict:
    ds = open_dataset(d)
    seqs = ds.sequences()
    paired = sum(s.pair().n_paired for s in seqs)
    images = sum(len(s.frames("Image")) for s in seqs)
    by_mod: dict[str, int] = {}
    n_files = 0
    for p in Path(d).rglob("*"):
        if p.is_file():
            n_files += 1
            key = p.parent.name if p.parent.parent.parent.name == cfg.split else "root"
            by_mod[key] = by_mod.get(key, 0) + p.stat().st_size
    total = sum(by_mod.values())
    return {
        "sequences": sequences,
        "duration_s": cfg.duration_s,
        "workers": workers,
        "wall_s": wall,
        "cpu_s": cpu,  # this process and its (finished) workers
        "cores_used": cpu / wall,  # below --workers: the machine was busy with other work
        "wall_s_per_flight": wall / sequences,
        "paired_frames": paired,
        "paired_per_min": paired / wall * 60,
        "image_pairs": images,
        "image_pairs_per_min": images / wall * 60,
        "files": n_files,
        "bytes_total": total,
        "bytes_per_paired_frame": total / max(paired, 1),
        "bytes_per_paired_frame_by_modality": {k: v / max(paired, 1) for k, v in sorted(by_mod.items())},
    }


def _measure(cfg, sequences: int, workers: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="prinet-bench-") as d:
        t0, cpu0 = time.perf_counter(), _cpu_s()
        simulate(cfg, d, sequences=sequences, seed=0, workers=workers)
        return _summarise(cfg, d, sequences, workers, time.perf_counter() - t0, _cpu_s() - cpu0)


def _measure_setups(cfg, sequences: int) -> dict:
    """One worker, each flight's set-up built afresh (as every flight did before the SetupCache) against one
    SetupCache for all (``simulate``'s path), flight by flight in turn, so a change in the machine's load
    falls on both alike."""
    cache = SetupCache()
    names = ("fresh_setup_1_worker", "cached_setup_1_worker")
    wall, cpu = dict.fromkeys(names, 0.0), dict.fromkeys(names, 0.0)
    with tempfile.TemporaryDirectory(prefix="prinet-bench-") as a, tempfile.TemporaryDirectory() as b:
        dirs = dict(zip(names, (a, b)))
        for d in dirs.values():
            write_calib(Path(d) / "calib.yaml", cfg.calib())
        for i in range(sequences):
            for name in names if i % 2 == 0 else names[::-1]:
                t0, cpu0 = time.perf_counter(), _cpu_s()
                simulate_sequence(cfg, i, 0, dirs[name], cache=cache if name.startswith("cached") else None)
                wall[name] += time.perf_counter() - t0
                cpu[name] += _cpu_s() - cpu0
        return {name: _summarise(cfg, dirs[name], sequences, 1, wall[name], cpu[name]) for name in names}


def _peak_rss_mb(scenario: str, duration: float, flights: int = 1) -> float:
    out = subprocess.run(
        [sys.executable, "-c", _MEM_SNIPPET, scenario, str(duration), str(flights)],
        capture_output=True,
        text=True,
        check=True,
    )
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0  # KiB


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="quick")
    parser.add_argument("--sequences", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--duration", type=float, default=None, help="seconds per sequence (default: the scenario's)"
    )
    parser.add_argument("--short", type=int, default=24, help="short flights of the demo's kind (0: skip)")
    parser.add_argument("--short-duration", type=float, default=6.0, help="seconds per short flight")
    parser.add_argument("--no-memory", action="store_true", help="skip the memory-vs-length check")
    args = parser.parse_args()
    cfg = load_scenario(args.scenario)
    if args.duration is not None:
        cfg = dataclasses.replace(cfg, duration_s=args.duration)
    load = os.getloadavg()[0]
    base = _measure(cfg, 1, 1)
    par = _measure(cfg, args.sequences, args.workers)
    short_runs = {}
    if args.short > 0:
        clocks = dataclasses.replace(cfg.clocks, camera_hz=CAMERA_HZ, label_hz=LABEL_HZ)
        demo = dataclasses.replace(cfg, duration_s=args.short_duration, clocks=clocks)
        short_runs = _measure_setups(demo, args.short)
        short_runs[f"simulate_{args.workers}_workers"] = _measure(demo, args.short, args.workers)
    mem = {}
    if not args.no_memory:
        short, long = max(cfg.duration_s / 4, 2.0), cfg.duration_s
        mem = {
            f"{short:g}s": _peak_rss_mb(args.scenario, short),
            f"{long:g}s": _peak_rss_mb(args.scenario, long),
        }
        if (
            args.short > 0
        ):  # a worker's process: 3 short flights sharing a SetupCache (beams kept, then reused)
            mem[f"3 x {args.short_duration:g}s cached"] = _peak_rss_mb(args.scenario, args.short_duration, 3)
    result = {
        "scenario": cfg.name,
        "duration_s": cfg.duration_s,
        "image_hw": [cfg.rig.cameras()["left"].camera.height, cfg.rig.cameras()["left"].camera.width],
        "cpu_count": os.cpu_count(),
        "load_avg_1min_before": load,
        "baseline_1_worker": base,
        "parallel": par,
        "speedup_vs_baseline": par["paired_per_min"] / base["paired_per_min"],
        "bar_paired_per_min": 1000,
        "ratio_to_bar": par["paired_per_min"] / 1000,
        "short_flights": short_runs,
        "short_cached_speedup_1_worker": {
            k: short_runs["fresh_setup_1_worker"][k] / short_runs["cached_setup_1_worker"][k]
            for k in ("wall_s", "cpu_s")
        }
        if short_runs
        else None,
        "peak_rss_mb_by_duration": mem,
    }
    print(
        f"scenario {cfg.name}: {cfg.duration_s:g} s sequences, views {result['image_hw'][1]}x{result['image_hw'][0]}, "
        f"{os.cpu_count()} cores, load {load:.2f}"
    )
    print(
        f"{'run':<34}{'seqs':>5}{'s/seq':>6}{'wall s':>8}{'cpu s':>7}{'cores':>6}{'paired':>7}{'paired/min':>11}"
        f"{'pairs/min':>10}{'MB/frame':>9}"
    )
    rows = [("baseline (1 worker)", base), (f"{args.workers} workers", par)]
    rows += [(f"short {k.replace('_', ' ')}", r) for k, r in short_runs.items()]
    for name, r in rows:
        print(
            f"{name:<34}{r['sequences']:>5}{r['duration_s']:>6g}{r['wall_s']:>8.1f}{r['cpu_s']:>7.1f}"
            f"{r['cores_used']:>6.2f}{r['paired_frames']:>7}"
            f"{r['paired_per_min']:>11.0f}{r['image_pairs_per_min']:>10.0f}{r['bytes_per_paired_frame'] / 1e6:>9.3f}"
        )
    print(
        f"speedup {result['speedup_vs_baseline']:.2f}x; vs the 1000 frames/min bar: {result['ratio_to_bar']:.2f}x"
    )
    print(
        "disk per paired frame (kB): "
        + ", ".join(f"{k} {v / 1e3:.2f}" for k, v in par["bytes_per_paired_frame_by_modality"].items())
    )
    if short_runs:
        speedup = result["short_cached_speedup_1_worker"]
        print(
            f"short flights, 1 worker: the cached set-up runs {speedup['wall_s']:.2f}x as fast as the fresh one "
            f"(wall), {speedup['cpu_s']:.2f}x (CPU); 120 such flights would take "
            + ", ".join(
                f"{k.replace('_', ' ')} {120 * r['wall_s_per_flight']:.0f} s" for k, r in short_runs.items()
            )
        )
    if mem:
        print("peak RSS of one sequence (MB): " + ", ".join(f"{k}: {v:.0f}" for k, v in mem.items()))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "simulate.json").write_text(json.dumps(result, indent=1))
    shutil.rmtree(RESULTS / "tmp", ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
