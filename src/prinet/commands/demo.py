"""prinet demo: the whole path on a small simulated set — simulate, preprocess, train, evaluate, compare.

Steps (each reused when a rerun finds it finished): simulate many short ``quick`` flights (``DIR/data``;
cameras at 10 Hz and labels at 5 Hz, :mod:`prinet.demodata`), preprocess them into a cache (``DIR/cache``),
train Image Only and Depth Only (stage 1), then PRI-Net from their encoders (stage 2, ``DIR/runs/prinet``),
evaluate the three on the held-out test sequences, and print per-axis RMSE per model beside the geometric floor
(``lidar_cluster``, ``box_fit``) and the train-mean ceiling, with PRI-Net's Z-axis change against Image Only, and the regime table (every estimator clean, under
Table II's interference, under LiDAR signal loss, on the samples without a point; :mod:`prinet.train.regimes`);
then deploy PRI-Net (ONNX export, a loopback server,
the edge over the test flights: bytes per frame and test RMSE per payload dtype, the edge's RMSE beside the
offline one, :mod:`prinet.deploy.demo`). ``DIR/rmse.png`` is the bar chart and ``DIR/demo.json`` the numbers
(and the wall time of each step).
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from prinet.commands.options import above, non_negative, positive

HELP = "simulate -> preprocess -> train Image Only, Depth Only, PRI-Net -> evaluate -> deploy -> RMSE tables"
EXAMPLES = """
  prinet demo                          # into ./prinet-demo (rerun: finished steps are reused)
  prinet demo --out /tmp/demo --sequences 12 --duration 5 --max-steps 40   # smaller and faster
"""
log = logging.getLogger("prinet.demo")
MODELS = (("Image Only", "stage1/image_only"), ("Depth Only", "stage1/depth_only"), ("PRI-Net", "."))
# Steps of each stage-1 run (stage 2: twice as many, the recipe's ratio): 15 minutes on a slow 2-core CPU.
DEMO_STEPS = 200


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="prinet-demo", help="working folder (default ./prinet-demo)")
    p.add_argument("--sequences", type=positive, default=120, help="simulated flights (default 120)")
    p.add_argument("--duration", type=above(0.0), default=6.0, help="seconds per flight (default 6)")
    p.add_argument("--seed", type=non_negative, default=0, help="simulation and training seed (default 0)")
    p.add_argument(
        "--max-steps",
        type=positive,
        default=DEMO_STEPS,
        help=f"optimiser steps of each stage-1 run; stage 2 takes twice as many (default {DEMO_STEPS})",
    )
    p.add_argument(
        "--workers", type=positive, default=2, help="processes for simulate/preprocess (default 2)"
    )
    p.add_argument("--no-progress", action="store_true")


def kept(args: argparse.Namespace) -> str:
    return f"finished steps are kept in {args.out}; the same command continues (finished steps are reused)"


def check_sequences(sequences: int, train) -> None:
    """Refuse a flight count the demo's split cannot use (a test part, then ``n_folds`` training folds)."""
    from prinet.data.splits import kfold, train_test_split

    keys = [f"train/seq{i:04d}" for i in range(sequences)]
    try:
        kfold(train_test_split(keys, train.test_fraction, train.split_seed).train, train.n_folds)
    except ValueError as exc:
        raise ValueError(f"--sequences {sequences}: too few flights for the demo's split ({exc})") from None


def demo_train_config(max_steps: int, seed: int):
    """The demo's TrainConfig: the default recipe (see docs/training.md) with ``max_steps`` per stage-1 run and
    twice as many in stage 2 (the recipe's 400 / 800 at half the budget, to fit 15 minutes); 5 folds as
    in the paper (120 flights: 24 test, ~19 validate, ~77 train). The step budget, not the data size, sets the
    training time; on 40 flights the image branch overfits and PRI-Net's residual inherits it (docs/accuracy.md)."""
    from prinet.train import TrainConfig

    return TrainConfig(max_steps=max_steps, fusion_max_steps=2 * max_steps, seed=seed, log_every_n_steps=5)


def rmse_table(results: dict) -> tuple[str, dict]:
    """The printed table and its numbers from each model's :class:`~prinet.train.records.EvalResult`:
    per-axis / mean RMSE per model, the geometric floor (``lidar_cluster``, ``box_fit``, when the results carry
    them), the train-mean ceiling, each row's ratio to ``lidar_cluster``, and PRI-Net's Z-axis change against
    Image Only (paper: -26.3 %)."""

    def row(metrics: dict) -> dict:
        return metrics["rmse_m"] | {"mean": metrics["rmse_mean_m"]}

    rows = {name: row(r.metrics) for name, r in results.items()}
    first = next(iter(results.values()))
    for name, entry in (first.baselines or {}).items():
        rows[f"{name} (floor)" if name == "lidar_cluster" else name] = row(entry["metrics"])
    rows["train mean (ceiling)"] = row(first.baseline_train_mean)
    z_change = None
    if "PRI-Net" in rows and "Image Only" in rows:
        z_change = 100.0 * (rows["PRI-Net"]["z"] - rows["Image Only"]["z"]) / rows["Image Only"]["z"]
    floor = rows.get("lidar_cluster (floor)")
    lines = [
        f"test RMSE [m] on {first.metrics['count']} samples of {len(first.sequences)} held-out flights",
        f"{'estimator':<22s} {'x':>8s} {'y':>8s} {'z':>8s} {'mean':>8s} {'x floor':>8s}",
    ]
    for name, r in rows.items():
        ratio = f"{r['mean'] / floor['mean']:8.2f}" if floor else f"{'':8s}"
        lines.append(f"{name:<22s} {r['x']:8.3f} {r['y']:8.3f} {r['z']:8.3f} {r['mean']:8.3f} {ratio}")
    if z_change is not None:
        lines.append(f"PRI-Net Z-axis RMSE vs Image Only: {z_change:+.1f} % (paper: -26.3 %)")
    return "\n".join(lines), {"rmse_m": rows, "z_change_vs_image_only_pct": z_change}


def class_table(results: dict) -> tuple[str, dict | None]:
    """The printed class table and its numbers: each model's class head's test accuracy per frame and per flight
    (its frames' mean probability), what ``predict`` writes with it (``deployed``: the size where measured), and
    the non-learned baselines on the same samples; ``("", None)`` without class heads."""

    def accuracies(c: dict) -> dict:
        return {"frame": c["frame"]["accuracy"], "flights": c["sequences"]["accuracy"]}

    rows = {}
    for name, r in results.items():
        if r.classification:
            rows[name] = accuracies(r.classification)
            if r.classification.get("deployed"):
                rows[f"{name} as predicted"] = accuracies(r.classification["deployed"])
    if not rows:
        return "", None
    first = next(r.classification for r in results.values() if r.classification)
    for name, entry in first["baselines"].items():
        flights = entry.get("sequences")
        rows[f"{name} classifier"] = {"frame": entry["accuracy"], "flights": flights and flights["accuracy"]}
    pct = lambda v: f"{'-':>8s}" if v is None else f"{100 * v:7.1f}%"  # noqa: E731
    lines = [
        f"class accuracy on {first['frame']['count']} test frames of {first['sequences']['count']} flights",
        f"{'classifier':<22s} {'frame':>8s} {'flight':>8s}",
    ]
    lines += [f"{name:<22s} {pct(r['frame'])} {pct(r['flights'])}" for name, r in rows.items()]
    return "\n".join(lines), rows


def run(args: argparse.Namespace) -> int:
    from prinet.train.trainer import quiet_lightning_logs

    quiet_lightning_logs(getattr(args, "debug", False))
    from prinet.demodata import preprocess_step, simulate_step
    from prinet.plots import plot_rmse
    from prinet.preprocess.dataset import NoiseConfig
    from prinet.storage import write_json
    from prinet.train import evaluate_run, train_stages
    from prinet.train.records import read_eval, write_eval
    from prinet.train.regimes import format_table, run_regimes

    out, progress = Path(args.out), not args.no_progress
    train = demo_train_config(args.max_steps, args.seed)  # every value is checked before any work
    check_sequences(args.sequences, train)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    walls: dict[str, float] = {}
    t0 = time.perf_counter()
    data = simulate_step(out, args.sequences, args.duration, args.seed, args.workers, progress)
    walls["simulate_s"] = time.perf_counter() - t0
    t = time.perf_counter()
    cache = preprocess_step(data, out, args.workers, progress)
    walls["preprocess_s"] = time.perf_counter() - t
    t = time.perf_counter()
    log.info(
        "[3/6] train: Image Only, Depth Only (stage 1), then PRI-Net from their encoders -> %s", out / "runs"
    )
    runs = out / "runs" / "prinet"
    train_stages(
        runs,
        cache,
        "prinet",
        train=train,
        resume=True,
        progress=progress,
    )
    walls["train_s"] = time.perf_counter() - t
    t = time.perf_counter()
    log.info("[4/6] evaluate on the held-out test flights")
    results = {}
    for name, sub in MODELS:
        path = runs / sub / "eval" / "test.json"
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            write_eval(path, evaluate_run(runs / sub, cache, NoiseConfig(), progress=progress))
        results[name] = read_eval(path)
    regimes = run_regimes(runs, cache)
    walls["evaluate_s"] = time.perf_counter() - t
    t = time.perf_counter()
    log.info(
        "[5/6] deploy: export ONNX, serve on loopback, edge over the test flights (f32, f16, i8 latents)"
    )
    import torch

    from prinet.deploy.demo import deploy_step, dtype_table, track_table

    torch.set_num_threads(1)  # the edge and the server share this process and the CPU (see `prinet edge`)
    deploy = deploy_step(runs, data, runs / "onnx", progress, plot=out / "flight.png")
    walls["deploy_s"] = time.perf_counter() - t
    table, numbers = rmse_table(results)
    classes, class_numbers = class_table(results)
    plot_rmse(numbers["rmse_m"], out / "rmse.png", "prinet demo: per-axis test RMSE (log scale)")
    walls["total_s"] = time.perf_counter() - t0
    log.info("[6/6] table, chart %s", out / "rmse.png")
    write_json(
        out / "demo.json",
        {
            **numbers,
            "class_accuracy": class_numbers,
            "regimes": regimes,
            "deploy": deploy,
            "wall": walls,
            "args": {k: v for k, v in vars(args).items() if not k.startswith("_")},
        },
    )
    print(table)
    if classes:
        print(classes)
    print(format_table(regimes, "test mean per-axis RMSE [m] by regime (ratio: PRI-Net over the best other)"))
    ours = results["PRI-Net"]  # the frames with a point, as the server answers them
    print(dtype_table(deploy, (ours.with_points or {}).get("model", ours.metrics)["rmse_mean_m"]))
    print(track_table(deploy["every_label"]))
    print(
        f"chart: {out / 'rmse.png'}   one flight: {out / 'flight.png'}   numbers: {out / 'demo.json'}   "
        f"this run: {walls['total_s'] / 60:.1f} min"
    )
    return 0
