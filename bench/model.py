"""Model speed: forward and forward+backward samples/s of every variant at both profiles, next to FLOPs.

FLOPs per sample are counted by ``torch.utils.flop_counter.FlopCounterMode`` (matmuls and convolutions,
2 FLOPs per multiply-add; elementwise ops such as BatchNorm/ReLU are not counted), so achieved GFLOP/s
= counted FLOPs x samples/s. Forward runs in eval mode under ``torch.inference_mode``; forward+backward
runs in train mode on the training loss (output + auxiliary heads + KL), gradients cleared each step.
Random inputs (``example_batch``), random weights. The baseline of each profile's ratios is the
Image Only model (ROI + box) measured in the same run.
Run: .venv/bin/python bench/model.py [--profiles quick paper] [--variants prinet ...] [--device cpu]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import print_table, time_call, write_results  # noqa: E402
from prinet.models import Batch, Latent, build_model, example_batch, list_models, model_profile  # noqa: E402

BATCH = {"quick": 16, "paper": 2}
MIN_TIME_S = {"quick": 1.0, "paper": 1.0}
BASELINE = "image_only"


def training_loss(latent: Latent, y: torch.Tensor) -> torch.Tensor:
    terms = [t for t in (y, latent.y_img, latent.y_depth) if t is not None]
    loss = sum(t.square().mean() for t in terms)
    return loss + (latent.kl.mean() if latent.kl is not None else 0.0)


def train_step(model: torch.nn.Module, batch: Batch) -> None:
    model.zero_grad(set_to_none=True)
    latent = model.encode(batch)
    training_loss(latent, model.regress(latent)).backward()


def forward_step(model: torch.nn.Module, batch: Batch) -> None:
    with torch.inference_mode():
        model(batch)


def count_flops(fn) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench_variant(name: str, profile: str, batch_size: int, device: torch.device) -> dict:
    cfg = model_profile(profile)
    model = build_model(name, cfg).to(device)
    batch = example_batch(cfg, batch_size, seed=0).to(device)
    params = sum(p.numel() for p in model.parameters())

    model.eval()
    fwd_flops = count_flops(lambda: forward_step(model, batch)) / batch_size
    fwd_s = time_call(lambda: (forward_step(model, batch), sync(device)), min_time_s=MIN_TIME_S[profile])
    model.train()
    train_flops = count_flops(lambda: train_step(model, batch)) / batch_size
    train_s = time_call(lambda: (train_step(model, batch), sync(device)), min_time_s=MIN_TIME_S[profile])
    return {
        "profile": profile,
        "variant": name,
        "batch": batch_size,
        "params": params,
        "latent_dim": model.latent_dim,
        "fwd_gflop": fwd_flops / 1e9,
        "fwd_samples_s": batch_size / fwd_s,
        "fwd_gflop_s": fwd_flops * batch_size / fwd_s / 1e9,
        "train_gflop": train_flops / 1e9,
        "train_samples_s": batch_size / train_s,
        "train_gflop_s": train_flops * batch_size / train_s / 1e9,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--profiles", nargs="+", default=["quick", "paper"], choices=["quick", "paper"])
    parser.add_argument("--variants", nargs="+", default=list_models(), choices=list_models())
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument("--batch-quick", type=int, default=BATCH["quick"])
    parser.add_argument("--batch-paper", type=int, default=BATCH["paper"])
    args = parser.parse_args()
    device = torch.device(args.device)
    batches = {"quick": args.batch_quick, "paper": args.batch_paper}
    variants = [BASELINE] + [v for v in args.variants if v != BASELINE]

    torch.manual_seed(0)
    start = time.perf_counter()
    rows = []
    for profile in args.profiles:
        for name in variants:
            row = bench_variant(name, profile, batches[profile], device)
            rows.append(row)
            print(f"  {profile:5s} {name:24s} done ({time.perf_counter() - start:.0f} s)", file=sys.stderr)
        base = next(r for r in rows if r["profile"] == profile and r["variant"] == BASELINE)
        for r in rows:
            if r["profile"] == profile:
                r["fwd_time_vs_image_only"] = base["fwd_samples_s"] / r["fwd_samples_s"]
                r["train_time_vs_image_only"] = base["train_samples_s"] / r["train_samples_s"]
    columns = ["profile", "variant", "batch", "params", "latent_dim", "fwd_gflop", "fwd_samples_s", "fwd_gflop_s",
               "train_gflop", "train_samples_s", "train_gflop_s", "fwd_time_vs_image_only"]  # fmt: skip
    print_table(rows, columns)
    write_results(
        "model",
        {
            "device": str(device),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "wall_s": time.perf_counter() - start,
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
