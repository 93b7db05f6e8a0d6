"""What every experiment shares: its settings (:class:`Settings`), the data and run store of an output folder
(:class:`Context`), progress over the planned runs, per-seed statistics and the files an experiment writes.

An experiment module defines ``NAME``, ``TITLE``, ``needs(settings) -> list[(RunSpec, NoiseConfig)]`` (the
evaluations it reads, so the planner knows every run before anything trains), ``measure(ctx) -> dict`` (the
metrics, JSON-ready), ``figures(metrics, folder)`` (PNG files drawn from those metrics only) and
``summary(metrics) -> str`` (markdown). :func:`run_experiment` writes ``DIR/NAME/metrics.json``, then draws
the figures from the file it wrote and writes ``DIR/NAME/summary.md``.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from prinet.experiments.store import NO_NOISE, RunSpec, RunStore, StoreConfig, with_stage1
from prinet.preprocess.dataset import NoiseConfig
from prinet.storage import atomic_write, read_json, write_json
from prinet.train.config import HardwareConfig

log = logging.getLogger("prinet.experiments")
AXES = ("x", "y", "z")
BASELINES = ("lidar_cluster", "box_fit", "train_mean")


@dataclass(frozen=True)
class Settings:
    """How an experiment runs: the profile, seeds per kind of experiment, data size and overrides.

    - ``seeds``: seeds of the model comparisons (input, fusion); ``split_seeds``: of the split comparison;
      ``sweep_seeds``: of the k and beta sweeps (splat, ib-noise, rate). ``--seeds N`` sets all three. The
      quick defaults (3, 3, 1) are what fits the 2.5 h budget of ``all`` (docs/experiments.md).
    - ``sequences`` / ``duration_s``: the simulated quick dataset (the demo's: 120 flights x 6 s).
    - ``max_steps``: a TrainConfig override for small runs, the steps of every stage (``None``: the profile's
      recipe).
    - ``cache``: an existing cache to use instead of simulating (required by the ``paper`` profile).
    """

    profile: str = "quick"
    seeds: int = 3
    split_seeds: int = 3
    sweep_seeds: int = 1
    sequences: int = 120
    duration_s: float = 6.0
    max_steps: int | None = None
    cache: Path | None = None
    hardware: HardwareConfig = HardwareConfig()
    workers: int = 2
    progress: bool = False

    @property
    def cv(self) -> bool:
        """The paper's protocol trains every configuration as 5-fold cross-validation."""
        return self.profile == "paper"

    def train_config(self):
        from prinet.profiles import profile

        train = profile(self.profile).train
        if self.max_steps is None:
            return train
        return dataclasses.replace(train, max_steps=self.max_steps, fusion_max_steps=self.max_steps)


QUICK = Settings()


@dataclass
class Context:
    """An output folder's data, cache and run store, and the progress over an experiment's planned runs."""

    out: Path
    settings: Settings
    store: RunStore
    planned: list[RunSpec] = field(default_factory=list)
    started: float = field(default_factory=time.perf_counter)

    def evaluate(self, run: RunSpec, noise: NoiseConfig = NO_NOISE):
        """The stored (or new) test evaluation of ``run``, logging which run of how many is being trained."""
        if not self.store.finished(run):
            done = sum(self.store.finished(s) for s in self.planned)
            log.info(
                "[run %d/%d] %s (elapsed %s)",
                min(done + 1, len(self.planned)),
                len(self.planned),
                self.store.label(run),
                elapsed(time.perf_counter() - self.started),
            )
        return self.store.evaluate(run, noise)


def elapsed(seconds: float) -> str:
    return f"{int(seconds // 3600)}:{int(seconds % 3600 // 60):02d}:{int(seconds % 60):02d}"


def prepare_data(out: Path, settings: Settings) -> Path:
    """The cache the experiments train on: ``settings.cache``, or the simulated quick dataset under ``out/work``
    (simulated and preprocessed as ``prinet demo`` does, reused when there)."""
    if settings.cache is not None:
        return Path(settings.cache)
    if settings.profile != "quick":
        raise ValueError(
            f"--profile {settings.profile}: give --cache (a cache built with `prinet preprocess --profile "
            f"{settings.profile}`); only the quick profile simulates its own data"
        )
    from prinet.demodata import preprocess_step, simulate_step

    work = out / "work"
    data = simulate_step(
        work, settings.sequences, settings.duration_s, 0, settings.workers, settings.progress
    )
    return preprocess_step(data, work, settings.workers, settings.progress)


def cache_path(out: Path, settings: Settings) -> Path:
    """Where :func:`prepare_data` finds or builds the cache."""
    return Path(settings.cache) if settings.cache is not None else out / "work" / "cache"


def open_store(out: Path, settings: Settings, cache: Path | None = None) -> RunStore:
    """The run store of ``out`` (nothing is built: the planner uses it before the data exists)."""
    from prinet.profiles import model_profile

    config = StoreConfig(
        cache or cache_path(out, settings),
        model_profile(settings.profile),
        settings.train_config(),
        settings.hardware,
        settings.cv,
        settings.progress,
    )
    return RunStore(out / "runs", config)


def open_context(out: Path, settings: Settings) -> Context:
    """The context of ``out``: its data prepared (simulated and preprocessed when needed) and its run store."""
    return Context(out, settings, open_store(out, settings, prepare_data(out, settings)))


def spread(values: Sequence[float]) -> dict:
    """Mean, sample standard deviation (0 for one value) and the values."""
    values = [float(v) for v in values]
    return {
        "mean": statistics.fmean(values),
        "std": statistics.stdev(values) if len(values) > 1 else 0.0,
        "values": values,
    }


def rmse_row(metrics: dict) -> dict:
    """``{"x", "y", "z", "mean"}`` metres of a :func:`~prinet.train.metrics.localization_metrics` result."""
    return {a: float(metrics["rmse_m"][a]) for a in AXES} | {"mean": float(metrics["rmse_mean_m"])}


def model_entry(results: Sequence) -> dict:
    """Per-axis RMSE of one model over seeds (``results``: one EvalResult per seed): per axis mean/std/values."""
    rows = [rmse_row(r.metrics) for r in results]
    return {a: spread([row[a] for row in rows]) for a in (*AXES, "mean")}


def baseline_rows(result) -> dict:
    """The geometric baselines and the training mean on the same test samples, per axis (metres)."""
    rows = {name: rmse_row(entry["metrics"]) for name, entry in (result.baselines or {}).items()}
    rows["train_mean"] = rmse_row(result.baseline_train_mean)
    rows["count"] = int(result.metrics["count"])
    return rows


def compare_models(
    ctx: Context, models: Sequence[tuple[str, str]], seeds: int, split_by: str = "sequence"
) -> dict:
    """Every ``(name, variant)`` of ``models`` over ``seeds`` seeds: per-axis test RMSE (mean, std, values),
    and the baselines on the same test samples (the test part is fixed by the split seed, not the seed)."""
    from prinet.experiments.store import spec

    out: dict = {"models": {}, "seeds": seeds, "split_by": split_by}
    first = None
    for name, model in models:
        results = [ctx.evaluate(spec(model, s, split_by=split_by)) for s in range(seeds)]
        out["models"][name] = model_entry(results) | {"variant": model}
        first = first or results[0]
    out["baselines"] = baseline_rows(first)
    return out


def comparison_needs(models: Sequence[tuple[str, str]], seeds: int, split_by: str = "sequence") -> list:
    """The evaluations :func:`compare_models` reads."""
    from prinet.experiments.store import spec

    return [(spec(m, s, split_by=split_by), NoiseConfig()) for _, m in models for s in range(seeds)]


def comparison_table(block: dict) -> list[str]:
    """Markdown table of a :func:`compare_models` result: models (mean ± std over seeds), then baselines."""
    lines = ["| estimator | X [m] | Y [m] | Z [m] | mean [m] |", "|---|---|---|---|---|"]
    for name, entry in block["models"].items():
        lines.append(f"| {name} | " + " | ".join(pm(entry[a]) for a in (*AXES, "mean")) + " |")
    return lines + baseline_table(block["baselines"])


def write_outputs(
    folder: Path, metrics: dict, figures: Callable[[dict, Path], list[Path]], summary: Callable[[dict], str]
) -> dict:
    """``metrics.json``, then the figures drawn from the file just written, then ``summary.md``."""
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / "metrics.json", metrics)
    stored = read_json(folder / "metrics.json")
    figures(stored, folder)
    atomic_write(folder / "summary.md", summary(stored) + "\n")
    return stored


def fmt(value: float | None, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def pm(entry: dict, digits: int = 3) -> str:
    """``0.123 ± 0.004`` of a :func:`spread` (no ± with one value)."""
    if len(entry["values"]) < 2:
        return fmt(entry["mean"], digits)
    return f"{fmt(entry['mean'], digits)} ± {fmt(entry['std'], digits)}"


def baseline_table(rows: dict) -> list[str]:
    """Markdown rows of the baselines (x, y, z, mean), for a table with those columns."""
    return [
        f"| {name} (baseline) | " + " | ".join(fmt(rows[name][a]) for a in (*AXES, "mean")) + " |"
        for name in BASELINES
        if name in rows
    ]


__all__ = [
    "AXES",
    "BASELINES",
    "QUICK",
    "Context",
    "Settings",
    "baseline_rows",
    "compare_models",
    "comparison_needs",
    "comparison_table",
    "model_entry",
    "open_context",
    "spread",
    "with_stage1",
    "write_outputs",
]
