"""prinet.experiments: one module per experiment of the paper's section V (and two beyond it), a shared run
store, a planner and the report (docs/experiments.md). ``volume``: the data volume per stage (Fig. 5), which
the ``data-volume`` experiment (:mod:`prinet.experiments.datavolume`) runs.

``run_experiment(name, out, settings)`` writes ``out/NAME/metrics.json``, its figures and ``summary.md``;
``run_all`` runs every experiment in :data:`ORDER` and ends with ``out/report.md``; ``plan`` lists the runs.
"""

from __future__ import annotations

import importlib
import logging
import time
from pathlib import Path
from types import ModuleType

log = logging.getLogger("prinet.experiments")

#: Experiment name -> module (imported when used). ``data-volume`` adapts :mod:`prinet.experiments.volume`.
MODULES = {
    "input": "prinet.experiments.input",
    "fusion": "prinet.experiments.fusion",
    "splat": "prinet.experiments.splat",
    "ib-noise": "prinet.experiments.ibnoise",
    "data-volume": "prinet.experiments.datavolume",
    "rate": "prinet.experiments.rate",
    "split": "prinet.experiments.split",
    "classify": "prinet.experiments.classify",
}
ORDER = tuple(MODULES)  # ``all``: the shared stage-1 runs come first (input), then the sweeps


def experiment(name: str) -> ModuleType:
    """The module of experiment ``name`` (an unknown name lists the known ones)."""
    if name not in MODULES:
        raise ValueError(f"experiment: unknown {name!r} (known: {', '.join(MODULES)}, all)")
    return importlib.import_module(MODULES[name])


class MissingRuns(ValueError):
    """Gathering experiment ``name`` found runs ``keys`` unfinished."""

    def __init__(self, name: str, keys: list[str]) -> None:
        super().__init__(f"experiment {name}: {len(keys)} runs not finished: {', '.join(keys)}")
        self.name, self.keys = name, keys


def run_experiment(name: str, out: str | Path, settings, ctx=None, planned=None) -> dict:
    """Run experiment ``name`` into ``out/NAME`` (training what its runs need, reusing what is finished);
    ``planned``: the runs progress counts against (default this experiment's). With a gathering store
    (``ctx.store.gather_only``) an unfinished run is :class:`MissingRuns`, naming every one, and nothing trains."""
    from prinet.experiments.plan import planned_runs
    from prinet.experiments.runner import open_context, write_outputs

    out = Path(out)
    mod = experiment(name)
    ctx = ctx or open_context(out, settings)
    if ctx.store.gather_only:
        runs = planned_runs([name], settings, ctx.store)
        missing = [ctx.store.key(s) for s in runs if not ctx.store.finished(s)]
        if missing:
            raise MissingRuns(name, missing)
    ctx.planned = planned if planned is not None else planned_runs([name], settings, ctx.store)
    t0 = time.perf_counter()
    log.info("experiment %s: %s (%d runs)", name, mod.TITLE, len(ctx.planned))
    metrics = mod.measure(ctx)
    metrics["settings"] = {
        "profile": settings.profile,
        "seeds": settings.seeds,
        "split_seeds": settings.split_seeds,
        "sweep_seeds": settings.sweep_seeds,
        "max_steps": ctx.store.config.train.max_steps,
        "cache": str(ctx.store.config.cache),
    }
    stored = write_outputs(out / name, metrics, mod.figures, mod.summary)
    log.info("experiment %s: done in %.0f s -> %s", name, time.perf_counter() - t0, out / name)
    return stored


def run_all(out: str | Path, settings, names: tuple[str, ...] = ORDER) -> Path:
    """Every experiment of ``names`` into ``out``, then ``out/report.md``."""
    from prinet.experiments.plan import planned_runs
    from prinet.experiments.report import write_report
    from prinet.experiments.runner import open_context

    out = Path(out)
    ctx = open_context(out, settings)
    everything = planned_runs(list(names), settings, ctx.store)
    for name in names:
        run_experiment(name, out, settings, ctx, everything)
    return write_report(out)


def gather(out: str | Path, settings, names: tuple[str, ...] = ORDER) -> tuple[Path, dict[str, list[str]]]:
    """The experiments of ``names`` whose runs have all finished (trained by other processes, e.g. the tasks
    of a plan: :mod:`prinet.experiments.jobs`) into ``out``, then ``out/report.md``; trains nothing. Returns the
    report and ``{experiment: unfinished run keys}`` of the experiments left out."""
    from prinet.experiments.report import write_report
    from prinet.experiments.runner import open_context

    out = Path(out)
    ctx = open_context(out, settings)
    ctx.store.gather_only = True
    missing: dict[str, list[str]] = {}
    for name in names:
        try:
            run_experiment(name, out, settings, ctx)
        except MissingRuns as exc:
            log.warning("%s", exc)
            missing[name] = exc.keys
    return write_report(out), missing


__all__ = ["MODULES", "ORDER", "MissingRuns", "experiment", "gather", "run_all", "run_experiment"]
