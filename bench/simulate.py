"""Simulator throughput: paired frames per minute of the ``quick`` scenario, disk per frame, memory vs length.

    .venv/bin/python bench/simulate.py [--scenario quick] [--sequences 2] [--workers 2] [--duration 30]

Runs the scenario twice in the same process tree: a baseline with one worker on one sequence, then
``--workers`` processes on ``--sequences`` sequences (the 2-core setting of the issue's bar: >= 1000 paired
frames per minute). "Paired" counts ground-truth times that pair with an image and an Avia frame within
50 ms (``prinet inspect``'s figure). Also measures the peak memory of one sequence at two durations in
fresh processes (streaming: it must not grow with length). Prints a table, writes bench/results/simulate.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from prinet.data.mmaud import open_dataset
from prinet.data.sim.simulator import load_scenario, simulate

RESULTS = Path(__file__).resolve().parent / "results"

_MEM_SNIPPET = """
import dataclasses, resource, sys, tempfile
from prinet.data.sim.simulator import load_scenario, simulate_sequence
cfg = dataclasses.replace(load_scenario(sys.argv[1]), duration_s=float(sys.argv[2]))
with tempfile.TemporaryDirectory() as d:
    simulate_sequence(cfg, 0, 0, d)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def _measure(cfg, sequences: int, workers: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="prinet-bench-") as d:
        t0 = time.perf_counter()
        simulate(cfg, d, sequences=sequences, seed=0, workers=workers)
        wall = time.perf_counter() - t0
        ds = open_dataset(d)
        paired = sum(s.pair().n_paired for s in ds.sequences())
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
        "workers": workers,
        "wall_s": wall,
        "paired_frames": paired,
        "paired_per_min": paired / wall * 60,
        "files": n_files,
        "bytes_total": total,
        "bytes_per_paired_frame": total / max(paired, 1),
        "bytes_per_paired_frame_by_modality": {k: v / max(paired, 1) for k, v in sorted(by_mod.items())},
    }


def _peak_rss_mb(scenario: str, duration: float) -> float:
    out = subprocess.run(
        [sys.executable, "-c", _MEM_SNIPPET, scenario, str(duration)],
        capture_output=True,
        text=True,
        check=True,
    )
    return int(out.stdout.strip().splitlines()[-1]) / 1024.0  # ru_maxrss is in KiB on Linux


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="quick")
    parser.add_argument("--sequences", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--duration", type=float, default=None, help="seconds per sequence (default: the scenario's)"
    )
    parser.add_argument("--no-memory", action="store_true", help="skip the memory-vs-length check")
    args = parser.parse_args()
    cfg = load_scenario(args.scenario)
    if args.duration is not None:
        cfg = dataclasses.replace(cfg, duration_s=args.duration)
    load = os.getloadavg()[0]
    base = _measure(cfg, 1, 1)
    par = _measure(cfg, args.sequences, args.workers)
    mem = {}
    if not args.no_memory:
        short, long = max(cfg.duration_s / 4, 2.0), cfg.duration_s
        mem = {
            f"{short:g}s": _peak_rss_mb(args.scenario, short),
            f"{long:g}s": _peak_rss_mb(args.scenario, long),
        }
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
        "peak_rss_mb_by_duration": mem,
    }
    print(
        f"scenario {cfg.name}: {cfg.duration_s:g} s sequences, views {result['image_hw'][1]}x{result['image_hw'][0]}, "
        f"{os.cpu_count()} cores, load {load:.2f}"
    )
    print(f"{'run':<22}{'seqs':>5}{'wall s':>9}{'paired':>8}{'paired/min':>12}{'MB/frame':>10}")
    for name, r in (("baseline (1 worker)", base), (f"{args.workers} workers", par)):
        print(
            f"{name:<22}{r['sequences']:>5}{r['wall_s']:>9.1f}{r['paired_frames']:>8}{r['paired_per_min']:>12.0f}"
            f"{r['bytes_per_paired_frame'] / 1e6:>10.3f}"
        )
    print(
        f"speedup {result['speedup_vs_baseline']:.2f}x; vs the 1000 frames/min bar: {result['ratio_to_bar']:.2f}x"
    )
    print(
        "disk per paired frame (kB): "
        + ", ".join(f"{k} {v / 1e3:.2f}" for k, v in par["bytes_per_paired_frame_by_modality"].items())
    )
    if mem:
        print("peak RSS of one sequence (MB): " + ", ".join(f"{k}: {v:.0f}" for k, v in mem.items()))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "simulate.json").write_text(json.dumps(result, indent=1))
    shutil.rmtree(RESULTS / "tmp", ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
