"""Model speed: forward and forward+backward samples/s of every variant at both profiles, next to FLOPs.

FLOPs per sample are counted by ``torch.utils.flop_counter.FlopCounterMode`` (matmuls and convolutions,
2 FLOPs per multiply-add; elementwise ops such as BatchNorm/ReLU are not counted), so achieved GFLOP/s
= counted FLOPs x samples/s. Forward runs in eval mode under ``torch.inference_mode``; forward+backward
runs in train mode on the training loss (output + auxiliary heads + KL), gradients cleared each step.
Random inputs (``example_batch``), random weights. Variants are timed round robin and each keeps its
fastest round (see ``bench_profile``); ratios are against Image Only (ROI + box) of the same run.
Run: .venv/bin/python bench/model.py [--profiles quick paper] [--variants prinet ...] [--device cpu]
       [--reference ref.json]   # also the device reference the experiment planner reads (--dry-run --reference)
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import print_table, write_results  # noqa: E402
from prinet.experiments.plan import write_reference  # noqa: E402
from prinet.models import Batch, Latent, build_model, example_batch, list_models  # noqa: E402
from prinet.profiles import model_profile  # noqa: E402

BATCH = {"quick": 16, "paper": 2}
REPEATS = {"quick": 5, "paper": 3}
BASELINE = "image_only"


def training_loss(latent: Latent, y: torch.Tensor) -> torch.Tensor:
    terms = [t for t in (y, latent.y_img, latent.y_depth) if t is not None]
    loss = sum(t.square().mean() for t in terms)
    return loss + (latent.kl.mean() if latent.kl is not None else 0.0)


def train_step(model: torch.nn.Module, batch: Batch) -> None:
    model.train()
    model.zero_grad(set_to_none=True)
    latent = model.encode(batch)
    training_loss(latent, model.regress(latent)).backward()


def forward_step(model: torch.nn.Module, batch: Batch) -> None:
    model.eval()
    with torch.inference_mode():
        model(batch)


def count_flops(fn) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def timed(fn, device: torch.device) -> float:
    t0 = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter() - t0


def bench_profile(
    names: list[str], profile: str, batch_size: int, repeats: int, device: torch.device
) -> list[dict]:
    """Every variant of one profile, timed round robin: each round times every (variant, mode) once and
    a variant keeps its fastest round. On a CPU shared with other work, interleaving spreads disturbance
    over all variants alike, and the least disturbed call estimates the model's own cost."""
    cfg = model_profile(profile)
    batch = example_batch(cfg, batch_size, seed=0).to(device)
    models = {name: build_model(name, cfg).to(device) for name in names}
    steps = {}
    for name, model in models.items():
        steps[name, "fwd"] = lambda m=model: forward_step(m, batch)
        steps[name, "train"] = lambda m=model: train_step(m, batch)
    flops = {key: count_flops(fn) / batch_size for key, fn in steps.items()}  # doubles as the warm-up
    best = dict.fromkeys(steps, float("inf"))
    for _ in range(repeats):
        for key, fn in steps.items():
            best[key] = min(best[key], timed(fn, device))
    rows = []
    for name, model in models.items():
        row = {
            "profile": profile,
            "variant": name,
            "batch": batch_size,
            "params": sum(p.numel() for p in model.parameters()),
            "latent_dim": model.latent_dim,
        }
        for mode in ("fwd", "train"):
            row[f"{mode}_gflop"] = flops[name, mode] / 1e9
            row[f"{mode}_samples_s"] = batch_size / best[name, mode]
            row[f"{mode}_gflop_s"] = flops[name, mode] * batch_size / best[name, mode] / 1e9
        rows.append(row)
    base = next(r for r in rows if r["variant"] == BASELINE)
    for r in rows:
        r["fwd_time_vs_image_only"] = base["fwd_samples_s"] / r["fwd_samples_s"]
        r["train_time_vs_image_only"] = base["train_samples_s"] / r["train_samples_s"]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--profiles", nargs="+", default=["quick", "paper"], choices=["quick", "paper"])
    parser.add_argument("--variants", nargs="+", default=list_models(), choices=list_models())
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument("--batch-quick", type=int, default=BATCH["quick"])
    parser.add_argument("--batch-paper", type=int, default=BATCH["paper"])
    parser.add_argument(
        "--reference",
        help="also write the device reference of `prinet experiment --dry-run --reference FILE` to this file",
    )
    args = parser.parse_args()
    device = torch.device(args.device)
    batches = {"quick": args.batch_quick, "paper": args.batch_paper}
    names = [BASELINE] + [v for v in args.variants if v != BASELINE]

    torch.manual_seed(0)
    load_before = os.getloadavg()[0]
    start = time.perf_counter()
    rows = []
    for profile in args.profiles:
        rows += bench_profile(names, profile, batches[profile], REPEATS[profile], device)
        print(f"  {profile} done ({time.perf_counter() - start:.0f} s)", file=sys.stderr)
    columns = [
        "profile",
        "variant",
        "batch",
        "params",
        "latent_dim",
        "fwd_gflop",
        "fwd_samples_s",
        "fwd_gflop_s",
        "train_gflop",
        "train_samples_s",
        "train_gflop_s",
        "fwd_time_vs_image_only",
    ]
    print_table(rows, columns)
    load_after = os.getloadavg()[0]
    print(f"1-min load average (other work on this CPU): {load_before:.2f} before, {load_after:.2f} after")
    write_results(
        "model",
        {
            "device": str(device),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "repeats": REPEATS,
            "wall_s": time.perf_counter() - start,
            "load_avg_1min": {"before": load_before, "after": load_after},
            "rows": rows,
        },
    )
    if args.reference:
        label = torch.cuda.get_device_name(device) if device.type == "cuda" else f"{os.cpu_count()}-core CPU"
        write_reference(args.reference, f"{label}, torch {torch.__version__}", rows)
        print(f"wrote the device reference {args.reference}")


if __name__ == "__main__":
    main()
