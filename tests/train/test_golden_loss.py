"""A tiny deterministic PRI-Net run reproduces a stored loss curve (silent changes to losses, data order,
initialisation or the optimizer show up here).

Regenerate after an *intended* change (and say why in the commit)::

    .venv/bin/python -m tests.train.test_golden_loss --regen

The run: synthetic cache (3 sequences x 8, seed 1, quick profile), PRI-Net, batch 4, 3 epochs (6 steps),
seed 0, CPU, one thread, ``torch.use_deterministic_algorithms``, ``num_workers=0``, in float64
(``--precision 64-true``): in float32 the rounding of the CPU's kernels (AVX2 vs AVX-512 paths) differed between
machines by 3e-5 at step 1 and grew to 4 % by step 6, so a float32 curve recorded on one CPU failed on another.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import lightning.pytorch as pl
import pytest
import torch

from prinet.config import load_yaml
from prinet.models.config import TABLE_I
from prinet.preprocess.cache import CacheConfig
from prinet.train import HardwareConfig, TrainConfig, train_run
from tests.fixtures.synthetic_cache import make_synthetic_cache

GOLDEN = Path(__file__).parent / "golden" / "prinet_tiny_loss.json"
CONFIG = TrainConfig(
    n_folds=2,
    batch_size=4,
    max_epochs=3,
    lr_new=1e-3,
    lr_encoder=1e-4,
    seed=0,
    deterministic=True,
    beta=1e-3,
    target="lidar",
    optimizer="adam",
    schedule="constant",
    max_steps=-1,
    point_dropout=0.0,
)  # the recipe this curve was recorded with (the defaults changed since: ray target, AdamW, one-cycle, beta 1e-5,
# point dropout)
FLOAT64 = HardwareConfig(precision="64-true")
RTOL = 1e-5


class Recorder(pl.Callback):
    def __init__(self):
        self.steps: list[dict] = []
        self.val: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        logged = {k: float(v) for k, v in trainer.callback_metrics.items() if k.endswith("_step")}
        self.steps.append({"loss": float(outputs["loss"]), **logged})

    def on_validation_end(self, trainer, pl_module):
        self.val.append(float(trainer.callback_metrics["val_loss"]))


def golden_curve(workdir: Path) -> dict:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # summation order of CPU kernels depends on the thread count
    try:
        # the quick cache as recorded: splat radius 2 (the profile's is 64 since)
        r2 = load_yaml(
            CacheConfig, Path(__file__).resolve().parents[2] / "configs" / "cache" / "quick-r2.yaml"
        )
        cache = make_synthetic_cache(workdir / "cache", n_sequences=3, per_sequence=8, seed=1, config=r2)
        rec = Recorder()
        # Table I (its Drop(0.2), left-only box MLP, depth fc and head, eq. (11)'s base) at 64 px, as recorded (the
        # defaults changed since)
        model = dataclasses.replace(TABLE_I, crop_hw=(64, 64), depth_hw=(64, 64))
        train_run(
            workdir / "run",
            cache,
            "prinet",
            model,
            train=CONFIG,
            hardware=FLOAT64,
            progress=False,
            callbacks=[rec],
        )
    finally:
        torch.set_num_threads(threads)
    return {
        "config": {
            "model": "prinet",
            "cache": "synthetic 3x8 seed 1",
            "precision": FLOAT64.precision,
            **CONFIG.__dict__,
        },
        "steps": rec.steps,
        "val_loss": rec.val,
    }


def test_loss_curve_matches_golden(tmp_path):
    golden = json.loads(GOLDEN.read_text())
    got = golden_curve(tmp_path)
    assert len(got["steps"]) == len(golden["steps"]) == 6
    for i, (a, b) in enumerate(zip(got["steps"], golden["steps"])):
        assert set(a) == set(b), f"step {i}: logged terms changed"
        for key in b:
            assert a[key] == pytest.approx(b[key], rel=RTOL), f"step {i} {key}"
    assert got["val_loss"] == pytest.approx(golden["val_loss"], rel=RTOL)
    assert {"train_loss_img_step", "train_loss_depth_step", "train_kl_step"} <= set(golden["steps"][0])


if __name__ == "__main__":
    if "--regen" not in sys.argv:
        sys.exit("usage: python -m tests.train.test_golden_loss --regen")
    with tempfile.TemporaryDirectory() as d:
        curve = golden_curve(Path(d))
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    GOLDEN.write_text(json.dumps(curve, indent=1) + "\n")
    print(f"wrote {GOLDEN}: losses {[round(s['loss'], 6) for s in curve['steps']]}")
