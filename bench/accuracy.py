"""Accuracy against the floor: Image Only, Depth Only and PRI-Net (two-stage) trained with the default recipe
on a simulated quick dataset, beside the geometric baselines, under LiDAR signal loss and on the samples
whose depth view holds no LiDAR point.

Steps (each reused when a rerun finds it finished, like ``prinet demo``): simulate ``--sequences`` quick
flights, preprocess them (the default cache keeps the no-point samples, flagged), train the three
models for every seed with ``TrainConfig(seed=s, max_steps=--max-steps)`` (``train_stages``: Image Only and
Depth Only first, then PRI-Net from their encoders), evaluate each run with ``mask_ratio`` 0 / 0.5 / 0.9 (the
no-point samples apart in each). Writes ``bench/results/accuracy.json`` (every number, training wall times),
``accuracy_curves.png`` (validation RMSE against step, baselines as horizontal lines) and
``accuracy_noise.png`` (mean RMSE against ``mask_ratio``), and prints the table.

Run: .venv/bin/python bench/accuracy.py [--seeds 3] [--sequences 48] [--max-steps 600] [--out DIR]
     [--set point_dropout=0.5 --tag pd50]  (a TrainConfig change: runs under runs-<tag>/, accuracy-<tag>.json)
     [--fusion prinet_gated simple_concat]  (more fusion variants from the same stage-1 runs)
     [--cache-config configs/cache/quick-r2.yaml --tag r2]  (another cache: cache-<tag>/)
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import RESULTS, write_results  # noqa: E402
from prinet.config import load_yaml  # noqa: E402
from prinet.demodata import preprocess_step, simulate_step  # noqa: E402
from prinet.models import STAGE1_ROLES  # noqa: E402
from prinet.plots import plot_curves, plot_series  # noqa: E402
from prinet.preprocess.cache import CacheConfig  # noqa: E402
from prinet.preprocess.dataset import NoiseConfig  # noqa: E402
from prinet.storage import read_json  # noqa: E402
from prinet.train import TrainConfig, evaluate_run, stage1_roles, train_run, train_stages  # noqa: E402
from prinet.train.records import EvalResult, read_eval, write_eval  # noqa: E402
from prinet.train.stages import fusion_train  # noqa: E402
from prinet.train.trainer import quiet_lightning_logs  # noqa: E402

MODELS = (("Image Only", "stage1/image_only"), ("Depth Only", "stage1/depth_only"), ("PRI-Net", "."))
# Other fusion variants (--fusion), each trained from the same seed's stage-1 runs into <seed>/<variant>.
FUSION_NAMES = {"prinet_gated": "PRI-Net, gated base", "simple_concat": "Simple Concat"}
MASK_RATIOS = (0.0, 0.5, 0.9)
log = logging.getLogger("bench.accuracy")


def evaluation(run: Path, cache: Path, noise: NoiseConfig, name: str) -> EvalResult:
    """``evaluate_run`` once, stored under ``run/eval/<name>.json`` and reused."""
    path = run / "eval" / f"{name}.json"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        write_eval(path, evaluate_run(run, cache, noise))
    return read_eval(path)


def val_curve(run: Path) -> list[tuple[int, float]]:
    """(step, validation mean RMSE in metres) of every validation in ``metrics.csv``."""
    with open(run / "metrics.csv", newline="") as f:
        return [
            (int(r["step"]), float(r["val_rmse_mean_m"]))
            for r in csv.DictReader(f)
            if r.get("val_rmse_mean_m")
        ]


def train_changes(pairs: list[str]) -> dict:
    """``["point_dropout=0.5", ...]`` as TrainConfig field values, typed like the field's default."""
    defaults = TrainConfig()
    changes = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not hasattr(defaults, key):
            raise SystemExit(
                f"bench/accuracy.py: --set {pair!r}: expected KEY=VALUE with a TrainConfig field"
            )
        default = getattr(defaults, key)
        if isinstance(default, str):
            changes[key] = value
        elif isinstance(default, bool):
            if value.lower() not in ("true", "false", "1", "0"):
                raise SystemExit(f"bench/accuracy.py: --set {pair!r}: expected true or false")
            changes[key] = value.lower() in ("true", "1")
        else:  # numbers (a None default is a float that is off)
            changes[key] = float(value) if default is None else type(default)(float(value))
    return changes


def spread(values: list[float]) -> dict:
    return {
        "mean": statistics.fmean(values),
        "std": statistics.stdev(values) if len(values) > 1 else 0.0,
        "values": values,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--out", default=str(RESULTS / "accuracy-work"), help="working folder (data, caches, runs)"
    )
    p.add_argument("--sequences", type=int, default=48, help="simulated flights (default 48)")
    p.add_argument("--duration", type=float, default=8.0, help="seconds per flight (default 8)")
    p.add_argument("--seeds", type=int, default=1, help="training seeds 0..N-1 (default 1)")
    p.add_argument("--max-steps", type=int, default=TrainConfig().max_steps, help="steps per training stage")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--set", nargs="+", default=[], metavar="KEY=VALUE", help="TrainConfig fields to change")
    p.add_argument("--tag", default="", help="name of this recipe's runs and results (with --set)")
    p.add_argument(
        "--cache-config", help="CacheConfig YAML instead of the quick profile's (with --tag: cache-<tag>/)"
    )
    p.add_argument(
        "--fusion",
        nargs="+",
        default=[],
        choices=sorted(FUSION_NAMES),
        help="more fusion variants, from PRI-Net's stage-1 runs",
    )
    args = p.parse_args()
    recipe = train_changes(args.set)
    if (recipe or args.cache_config) and not args.tag:
        p.error("--set and --cache-config need a --tag, so that the default recipe's runs and results stay")
    suffix = f"-{args.tag}" if args.tag else ""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    quiet_lightning_logs()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = simulate_step(out, args.sequences, args.duration, 0, args.workers, progress=True)
    cache_config = load_yaml(CacheConfig, args.cache_config) if args.cache_config else None
    cache_suffix = suffix if cache_config else ""
    cache = preprocess_step(data, out, args.workers, True, config=cache_config, suffix=cache_suffix)

    models = MODELS + tuple((FUSION_NAMES[v], v) for v in args.fusion)
    runs, walls = {}, {}
    for seed in range(args.seeds):
        root = out / f"runs{suffix}" / f"seed{seed}"
        t0 = time.perf_counter()
        train = TrainConfig(seed=seed, max_steps=args.max_steps, **recipe)
        train_stages(root, cache, "prinet", train=train, resume=True)
        for name in args.fusion:
            stage1 = {role: root / "stage1" / STAGE1_ROLES[role].variant for role in stage1_roles(name)}
            train_run(root / name, cache, name, train=fusion_train(train), init_from=stage1, resume=True)
        runs[seed] = root
        walls[seed] = {name: read_json(root / sub / "summary.json")["wall_s"] for name, sub in models}
        walls[seed]["two_stage_total_s"] = sum(walls[seed][name] for name, _ in MODELS)
        log.info("seed %d trained in %.0f s (this call)", seed, time.perf_counter() - t0)

    results: dict = {"models": {}, "baselines": {}, "args": vars(args), "wall_s": walls}
    curves = {}
    for name, sub in models:
        per_seed = []
        for seed, root in runs.items():
            run = root / sub
            evals = {
                f"mask_ratio_{r:g}": evaluation(
                    run, cache, NoiseConfig(mask_ratio=r, seed=1), f"test_ratio{r:g}"
                )
                for r in MASK_RATIOS
            }
            evals["keep_no_points"] = evaluation(run, cache, NoiseConfig(), "test_keep_no_points")
            per_seed.append(evals)
            if seed == 0:
                curves[name] = val_curve(run)
        first = per_seed[0]
        results["models"][name] = {
            key: {
                "rmse_mean_m": spread([e[key].metrics["rmse_mean_m"] for e in per_seed]),
                "rmse_z_m": spread([e[key].metrics["rmse_m"]["z"] for e in per_seed]),
                "rmse_m": first[key].metrics["rmse_m"],
                "no_points_rmse_mean_m": (first[key].no_points.get("model") or {}).get("rmse_mean_m"),
            }
            for key in first
        }
        for key, e in first.items():  # baselines do not depend on the seed or the model
            results["baselines"].setdefault(
                key,
                {
                    "lidar_cluster": e.baselines["lidar_cluster"]["metrics"]["rmse_mean_m"],
                    "lidar_cluster_fallbacks": e.baselines["lidar_cluster"]["fallback_total"],
                    "box_fit": e.baselines["box_fit"]["metrics"]["rmse_mean_m"],
                    "train_mean": e.baseline_train_mean["rmse_mean_m"],
                    "count": e.metrics["count"],
                    "no_points_count": e.no_points["count"],
                    "no_points_lidar_cluster": (e.no_points.get("lidar_cluster") or {}).get("rmse_mean_m"),
                    "no_points_box_fit": (e.no_points.get("box_fit") or {}).get("rmse_mean_m"),
                },
            )
    floor = results["baselines"]["mask_ratio_0"]
    results["ratio_to_lidar_cluster"] = {
        name: r["mask_ratio_0"]["rmse_mean_m"]["mean"] / floor["lidar_cluster"]
        for name, r in results["models"].items()
    }
    results["curves"] = curves
    results["recipe"] = recipe
    path = write_results(f"accuracy{suffix}", results)

    lines = {k: floor[k] for k in ("lidar_cluster", "box_fit", "train_mean")}
    plot_curves(
        curves, lines, RESULTS / f"accuracy{suffix}_curves.png", "validation RMSE during training (seed 0)"
    )
    series = {
        name: [r[f"mask_ratio_{m:g}"]["rmse_mean_m"]["mean"] for m in MASK_RATIOS]
        for name, r in results["models"].items()
    }
    for b in ("lidar_cluster", "box_fit"):
        series[b] = [results["baselines"][f"mask_ratio_{m:g}"][b] for m in MASK_RATIOS]
    plot_series(
        list(MASK_RATIOS),
        series,
        RESULTS / f"accuracy{suffix}_noise.png",
        "LiDAR signal loss (mask_ratio)",
        "test mean per-axis RMSE [m]",
        "accuracy under LiDAR signal loss",
    )

    print(f"\ntest mean per-axis RMSE [m], {floor['count']} test samples, {args.seeds} seed(s) (mean ± std)")
    header = ["model", *(f"ratio {m:g}" for m in MASK_RATIOS), "no-point", "x floor", "train s (seed 0)"]
    print(" | ".join(header))
    for name, r in results["models"].items():
        cells = [
            f"{r[f'mask_ratio_{m:g}']['rmse_mean_m']['mean']:.3f} ± {r[f'mask_ratio_{m:g}']['rmse_mean_m']['std']:.3f}"
            for m in MASK_RATIOS
        ]
        nop = r["keep_no_points"]["no_points_rmse_mean_m"]
        cells += [
            f"{nop:.3f}" if nop is not None else "-",
            f"{results['ratio_to_lidar_cluster'][name]:.2f}",
            f"{walls[0][name]:.0f}",
        ]
        print(" | ".join([name, *cells]))
    for b in ("lidar_cluster", "box_fit", "train_mean"):
        cells = [f"{results['baselines'][f'mask_ratio_{m:g}'][b]:.3f}" for m in MASK_RATIOS]
        nop = results["baselines"]["keep_no_points"].get(f"no_points_{b}")
        print(" | ".join([b, *cells, f"{nop:.3f}" if nop is not None else "-", "", ""]))
    fb = [results["baselines"][f"mask_ratio_{m:g}"]["lidar_cluster_fallbacks"] for m in MASK_RATIOS]
    print(
        f"lidar_cluster fallbacks to box_fit per mask_ratio: {fb}; no-point test samples (keep-no-points "
        f"cache): {results['baselines']['keep_no_points']['no_points_count']}"
    )
    print(f"PRI-Net two-stage wall time (seed 0): {walls[0]['two_stage_total_s'] / 60:.1f} min;  {path}")
    return 0 if all(math.isfinite(v) for v in results["ratio_to_lidar_cluster"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
