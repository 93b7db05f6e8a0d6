"""Training throughput: samples/s of a real ``train_run`` (Lightning + CacheDataModule over a cache on disk)
against the model's own forward+backward on in-memory tensors at the same batch size.

Contenders, per model (quick profile, batch 32, CPU, default threads, ``num_workers=0``):
- ``fwd+bwd (memory)``: ``encode`` + ``regress`` + the training loss + ``backward`` on one pre-built batch
  (train mode, gradients cleared each step): the model's own speed, the baseline;
- ``fwd+bwd+Adam (memory)``: the same plus the optimizer step (what training cannot avoid);
- ``train_run (cache)``: :func:`prinet.train.train_run` on a synthetic quick cache written to disk, timed by a
  callback over training batches only (from the end of one batch to the end of the next: data fetching,
  host->device copy, Lightning's loop and logging, forward, backward, optimizer step).
Every round runs each contender for ``--steps`` steps after ``--warmup`` steps; rounds alternate the
contenders so load from other processes hits them alike; the table shows medians over rounds, and the ratio
``train_run / fwd+bwd`` is the issue's bar (>= 0.8: the data path is not the bottleneck).
Run: .venv/bin/python bench/train.py [--models prinet image_only] [--rounds 3] [--steps 8]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import tempfile
import time
from pathlib import Path

import lightning.pytorch as pl
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import print_table, write_results  # noqa: E402
from prinet.models import build_model, example_batch  # noqa: E402
from prinet.profiles import model_profile  # noqa: E402
from prinet.train import TrainConfig, train_run  # noqa: E402
from prinet.train.losses import localization_loss  # noqa: E402
from tests.fixtures.synthetic_cache import make_synthetic_cache  # noqa: E402

BATCH = 32


class BatchTimer(pl.Callback):
    """Seconds and samples of training batches after ``warmup`` (validation and checkpoints excluded)."""

    def __init__(self, warmup: int) -> None:
        self.warmup, self.seconds, self.samples, self._mark = warmup, 0.0, 0, None

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._mark = time.perf_counter()

    def on_validation_end(self, trainer, pl_module) -> None:
        self._mark = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        now = time.perf_counter()
        if trainer.global_step > self.warmup and self._mark is not None:
            self.seconds += now - self._mark
            self.samples += batch.batch_size
        self._mark = now


def memory_steps(name: str, steps: int, warmup: int, optimizer: bool) -> float:
    """Samples/s of in-memory forward+backward (and Adam) of ``name`` at batch 32."""
    cfg = model_profile("quick")
    torch.manual_seed(0)
    model = build_model(name, cfg).train()
    batch = example_batch(cfg, BATCH)
    train = TrainConfig()
    opt = torch.optim.Adam(model.parameters(), lr=train.lr_new, weight_decay=train.weight_decay, foreach=True)
    elapsed = 0.0
    for i in range(warmup + steps):
        t0 = time.perf_counter()
        model.zero_grad(set_to_none=True)
        latent = model.encode(batch)
        localization_loss(
            model, latent, model.regress(latent), batch.target, train.objective
        ).total.backward()
        if optimizer:
            opt.step()
        if i >= warmup:
            elapsed += time.perf_counter() - t0
    return steps * BATCH / elapsed


def train_run_steps(name: str, cache: Path, work: Path, steps: int, warmup: int) -> float:
    timer = BatchTimer(warmup)
    cfg = TrainConfig(
        batch_size=BATCH, max_steps=warmup + steps, max_epochs=1, n_folds=8, log_every_n_steps=1
    )
    train_run(work / name, cache, name, train=cfg, force=True, progress=False, callbacks=[timer])
    return timer.samples / timer.seconds


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", default=["prinet"])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--warmup", type=int, default=2)
    args = p.parse_args()
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    t_start = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        need = (args.warmup + args.steps) * BATCH  # one epoch holds every timed step
        cache = make_synthetic_cache(work / "cache", n_sequences=10, per_sequence=-(-need // 6), seed=0)
        for name in args.models:
            runs: dict[str, list[float]] = {
                "fwd+bwd (memory)": [],
                "fwd+bwd+Adam (memory)": [],
                "train_run (cache)": [],
            }
            for _ in range(args.rounds):
                runs["fwd+bwd (memory)"].append(memory_steps(name, args.steps, args.warmup, optimizer=False))
                runs["fwd+bwd+Adam (memory)"].append(
                    memory_steps(name, args.steps, args.warmup, optimizer=True)
                )
                runs["train_run (cache)"].append(train_run_steps(name, cache, work, args.steps, args.warmup))
            ratios = [t / f for t, f in zip(runs["train_run (cache)"], runs["fwd+bwd (memory)"])]
            base = statistics.median(runs["fwd+bwd (memory)"])
            for contender, values in runs.items():
                rows.append(
                    {
                        "model": name,
                        "contender": contender,
                        "batch": BATCH,
                        "samples_s": statistics.median(values),
                        "samples_s_rounds": values,
                        "vs_fwd_bwd": statistics.median(values) / base,
                    }
                )
            rows[-1]["vs_fwd_bwd_per_round"] = ratios
            rows[-1]["vs_fwd_bwd"] = statistics.median(ratios)
    print_table(rows, ["model", "contender", "batch", "samples_s", "vs_fwd_bwd"])
    write_results(
        "train",
        {
            "profile": "quick",
            "device": "cpu",
            "threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "rounds": args.rounds,
            "steps": args.steps,
            "warmup": args.warmup,
            "wall_s": time.perf_counter() - t_start,
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
