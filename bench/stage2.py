"""Stage-2 training speed with the frozen stereo encoder's output reused per sample (``FeatureMemo``) against
running the encoder at every step, on the same stage-1 runs in the same process.

Setup: a synthetic quick cache on disk, stage-1 Image Only and Depth Only runs (a few steps: their weights do
not matter for speed), then per round one PRI-Net stage-2 run of ``--epochs`` epochs with the memo and one
without (``LocalizationModule.reuse_frozen_features``), alternating so load from other processes hits both
alike. Timed: whole ``train_run`` wall (validation and checkpoints included, as a user waits for it) and the
training batches after the first epoch (the memo's steady state). The table shows medians over rounds and
the ratio ``without / with`` (> 1: the memo is faster).
Run: .venv/bin/python bench/stage2.py [--rounds 2] [--epochs 3]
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import print_table, write_results  # noqa: E402
from prinet.train import TrainConfig, train_run  # noqa: E402
from prinet.train.module import LocalizationModule  # noqa: E402
from tests.fixtures.synthetic_cache import make_synthetic_cache  # noqa: E402

BATCH = 32


class LaterEpochs(pl.Callback):
    """Seconds of training batches after the first epoch (from the end of one batch to the end of the next)."""

    def __init__(self) -> None:
        self.seconds, self.steps, self._mark = 0.0, 0, None

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._mark = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        now = time.perf_counter()
        if trainer.current_epoch > 0:
            self.seconds += now - self._mark
            self.steps += 1
        self._mark = now


def stage2(work: Path, cache: Path, stage1: dict, epochs: int, memo: bool, name: str) -> tuple[float, float]:
    LocalizationModule.reuse_frozen_features = memo
    timer = LaterEpochs()
    cfg = TrainConfig(batch_size=BATCH, max_epochs=epochs, max_steps=-1, n_folds=5)
    t0 = time.perf_counter()
    train_run(
        work / name,
        cache,
        "prinet",
        train=cfg,
        init_from=stage1,
        force=True,
        progress=False,
        callbacks=[timer],
    )
    return time.perf_counter() - t0, timer.seconds / max(timer.steps, 1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--epochs", type=int, default=3)
    args = p.parse_args()
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    t_start = time.perf_counter()
    results: dict[str, dict[str, list[float]]] = {
        "memo": {"wall_s": [], "step_s": []},
        "every step": {"wall_s": [], "step_s": []},
    }
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        cache = make_synthetic_cache(work / "cache", n_sequences=10, per_sequence=40, seed=0)
        quick = TrainConfig(batch_size=BATCH, max_steps=3, n_folds=5)
        stage1 = {}
        for role, variant in (("image", "image_only"), ("depth", "depth_only")):
            train_run(work / variant, cache, variant, train=quick, progress=False)
            stage1[role] = work / variant
        for r in range(args.rounds):
            for label, memo in (("memo", True), ("every step", False)):
                wall, step = stage2(work, cache, stage1, args.epochs, memo, f"r{r}-{label.replace(' ', '_')}")
                results[label]["wall_s"].append(wall)
                results[label]["step_s"].append(step)
        LocalizationModule.reuse_frozen_features = True
    base = {k: statistics.median(v) for k, v in results["every step"].items()}
    rows = []
    for label, values in results.items():
        med = {k: statistics.median(v) for k, v in values.items()}
        rows.append(
            {
                "contender": label,
                "wall_s": med["wall_s"],
                "step_s_after_epoch_1": med["step_s"],
                "wall_speedup": base["wall_s"] / med["wall_s"],
                "step_speedup": base["step_s"] / med["step_s"],
                "rounds": values,
            }
        )
    print_table(rows, ["contender", "wall_s", "step_s_after_epoch_1", "wall_speedup", "step_speedup"])
    write_results(
        "stage2",
        {
            "profile": "quick (synthetic cache, 10 x 40 samples)",
            "device": "cpu",
            "batch": BATCH,
            "epochs": args.epochs,
            "rounds": args.rounds,
            "rows": rows,
            "seconds": time.perf_counter() - t_start,
        },
    )


if __name__ == "__main__":
    main()
