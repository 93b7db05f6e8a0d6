"""Run by tests/train/test_ddp.py: a 2-process DDP (gloo, CPU) training run that records what each rank saw.

Usage: python tests/train/ddp_script.py CACHE RUN_DIR  (Lightning re-launches it for rank 1 itself)
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import lightning.pytorch as pl
import torch

from prinet.train import HardwareConfig, TrainConfig, train_run


class RankRecorder(pl.Callback):
    """Targets of every training batch this rank saw (per epoch), and its final weights' hash."""

    def __init__(self, out: Path) -> None:
        self.out, self.seen = out, {}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        self.seen.setdefault(trainer.current_epoch, []).extend(batch.target.tolist())

    def on_train_end(self, trainer, pl_module):
        flat = torch.cat([p.detach().flatten() for p in pl_module.model.parameters()]).numpy().tobytes()
        record = {
            "rank": trainer.global_rank,
            "world": trainer.world_size,
            "seen": self.seen,
            "params_sha": hashlib.sha256(flat).hexdigest(),
            "val_loss": float(trainer.callback_metrics["val_loss"]),
        }
        (self.out / f"rank{trainer.global_rank}.json").write_text(json.dumps(record))


if __name__ == "__main__":
    cache, run = Path(sys.argv[1]), Path(sys.argv[2])
    record_dir = run.parent
    hardware = HardwareConfig(accelerator="cpu", devices="2", strategy="ddp")
    train = TrainConfig(n_folds=2, batch_size=4, max_epochs=2)
    train_run(
        run,
        cache,
        "depth_only",
        train=train,
        hardware=hardware,
        progress=False,
        callbacks=[RankRecorder(record_dir)],
    )
