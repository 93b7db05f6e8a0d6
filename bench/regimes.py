"""The regime table (:mod:`prinet.train.regimes`): test mean per-axis RMSE [m] of PRI-Net, its two stage-1 runs
(Image Only, Depth Only) and the geometric baselines, clean, under Table II's interference, under LiDAR signal
loss and on every test sample including those whose depth view holds no LiDAR point, with the emptied parts.
Several runs (seeds): every run's table and the mean ± std over runs per cell. Writes
``bench/results/regimes[-TAG].json`` and ``regimes[-TAG].png`` (or both under ``--out``); prints the tables.

Run: .venv/bin/python bench/regimes.py --runs RUN [RUN ...] [--cache CACHE] [--split test] [--out DIR]
     [--tag TAG] [--device cpu] [--full]  (each RUN a two-stage PRI-Net run: RUN/stage1/{image_only,depth_only};
     --full: also one factor at a time, prinet.train.regimes.FACTORS)
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import RESULTS, write_results  # noqa: E402
from prinet.plots import save_figure  # noqa: E402
from prinet.preprocess.cache import Cache  # noqa: E402
from prinet.train.hardware import check_device  # noqa: E402
from prinet.train.records import read_run_record  # noqa: E402
from prinet.train.regimes import (  # noqa: E402
    ESTIMATORS,
    FACTORS,
    REGIMES,
    check_run,
    format_table,
    mean_table,
    predict_run,
    regime_table,
)

log = logging.getLogger("bench.regimes")


def plot_regimes(table: dict, path: Path, title: str) -> None:
    """Grouped bars: mean per-axis RMSE per regime (groups) per estimator (bars), std over runs as error bars,
    log scale (the parts stay in the printed table)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in table if "rmse_m" in table[n]]
    width = 0.8 / len(ESTIMATORS)
    fig, ax = plt.subplots(figsize=(10, 4.2), dpi=120)
    for i, e in enumerate(ESTIMATORS):
        cells = [table[n]["rmse_m"][e]["mean"] for n in names]
        offset = (i - (len(ESTIMATORS) - 1) / 2) * width
        means, stds = [c["mean"] for c in cells], [c["std"] for c in cells]
        ax.bar(np.arange(len(names)) + offset, means, width, yerr=stds, capsize=2, label=e)
    ax.set_xticks(np.arange(len(names)), names)
    ax.set_ylabel("test mean per-axis RMSE [m] (log scale)")
    ax.set_yscale("log")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--runs", nargs="+", required=True, help="two-stage PRI-Net run folders (e.g. one per seed)"
    )
    p.add_argument("--cache", help="cache to evaluate on (default: the first run's training cache)")
    p.add_argument(
        "--split", default="test", choices=("test", "val", "train"), help="part of each run's split"
    )
    p.add_argument("--out", help="folder for the JSON and the PNG (default: bench/results/)")
    p.add_argument("--tag", default="", help="name of the results: regimes-<tag>.json")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--full", action="store_true", help="also one factor at a time (occlusion alone, loss alone, ...)"
    )
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    runs = [Path(r) for r in args.runs]
    for run in runs:
        try:
            check_run(run)
        except ValueError as exc:
            raise SystemExit(f"bench/regimes.py: {exc}") from None
    check_device(args.device)
    cache_root = Path(args.cache) if args.cache else Path(read_run_record(runs[0]).data.cache)
    cache = Cache(cache_root)

    tables = []
    for i, run in enumerate(runs):
        log.info("run %d/%d: %s", i + 1, len(runs), run)
        regimes = {**REGIMES, **FACTORS} if args.full else REGIMES
        tables.append(regime_table(*predict_run(run, cache, args.split, regimes, args.device), regimes))
        print("\n" + format_table(tables[-1], f"{run}: {args.split} mean per-axis RMSE [m]"))
    mean = mean_table(tables)
    print(
        "\n" + format_table(mean, f"mean ± std over {len(runs)} run(s): {args.split} mean per-axis RMSE [m]")
    )

    name = f"regimes-{args.tag}" if args.tag else "regimes"
    payload = {
        "runs": [str(r.resolve()) for r in runs],
        "cache": str(cache_root.resolve()),
        "split": args.split,
        "regimes": {n: asdict(r) for n, r in regimes.items()},
        "per_run": [{"run": str(r), "table": t} for r, t in zip(runs, tables)],
        "mean": mean,
        "args": vars(args),
    }
    out = Path(args.out) if args.out else RESULTS
    write_results(name, payload, out)
    plot_regimes(mean, out / f"{name}.png", f"{args.split} RMSE per regime, mean over {len(runs)} run(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
