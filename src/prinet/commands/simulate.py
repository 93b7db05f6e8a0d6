"""``prinet simulate``: write synthetic flights in the MMAUD layout (plus calib.yaml and drone boxes)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from prinet.commands.options import non_negative, positive

HELP = "simulate drone flights seen by a MMAUD-like ground station, written in the MMAUD layout"

EXAMPLES = """
  prinet simulate --scenario quick --out data/sim                 # 8 x 30 s, 320x240 fisheyes
  prinet simulate --scenario mmaud_like --out data/mmaud_sim --sequences 4 --seed 1
  prinet simulate --scenario my_scenario.yaml --out data/custom --workers 2
Scenarios: YAML files in prinet/configs/scenarios/ (quick, mmaud_like) or your own file with the same keys
(unknown keys are errors; see docs/data.md). The same --seed gives bit-for-bit the same files."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", required=True, help="scenario name (quick, mmaud_like) or a YAML file")
    parser.add_argument("--out", required=True, help="dataset root to write (created if missing)")
    parser.add_argument(
        "--sequences", type=positive, default=None, help="number of sequences (default: the scenario's)"
    )
    parser.add_argument("--seed", type=non_negative, default=0, help="random seed (default: 0)")
    parser.add_argument(
        "--workers",
        type=positive,
        default=None,
        help="parallel processes (default: min(cores, sequences); at most one per core)",
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="allow writing into a split folder that has sequences"
    )
    parser.add_argument("--no-progress", action="store_true")


def kept(args: argparse.Namespace) -> str:
    return (
        f"finished sequences are kept in {args.out} (no partial one); the same command with --overwrite "
        "writes them again bit for bit"
    )


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from prinet.data.sim.simulator import (
        check_scenario_memory,
        frames_per_sequence,
        load_scenario,
        sequence_name,
        simulate,
    )
    from prinet.resources import cpu_count, worker_count

    cfg = load_scenario(args.scenario)
    n = cfg.sequences if args.sequences is None else args.sequences
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    clash = [sequence_name(cfg, i) for i in range(n) if (out / cfg.split / sequence_name(cfg, i)).exists()]
    if clash and not args.overwrite:
        raise ValueError(
            f"--out {out}: {cfg.split}/{clash[0]} already exists (use --overwrite or another --out)"
        )
    workers = min(worker_count(args.workers) if args.workers is not None else cpu_count(), n)
    check_scenario_memory(cfg, workers)  # before the progress bar
    total = n * frames_per_sequence(cfg)
    with tqdm(
        total=total, desc=f"simulate {cfg.name}", unit="file", file=sys.stderr, disable=args.no_progress
    ) as bar:
        run_info = simulate(cfg, out, sequences=n, seed=args.seed, workers=workers, progress=bar.update)
    written = sum(sum(s["frames"].values()) for s in run_info["sequences"])
    print(f"wrote {n} sequences ({written} files) of scenario {cfg.name!r} to {out}")
    return 0
