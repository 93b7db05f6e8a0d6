"""Experiments as independent jobs: a plan file of distinct runs, one run per task, and a gathering step.

A cluster does not run ``prinet experiment all`` as one process: ``prinet experiment NAME --plan-out plan.json``
prepares the data and writes every distinct run the experiments need (:func:`write_plan`), each with the runs it
needs first (a stage-2 run needs its stage-1 runs) and its *wave* (0: needs nothing; ``w``: needs runs of waves
below ``w``), numbered wave by wave, so that a scheduler's array job per wave (a range of indices), each after
the previous one, respects them all (``scripts/slurm/submit.sh``). ``prinet experiment run --plan plan.json
--index I`` trains exactly run ``I`` on the task's own hardware options, and its evaluations (:func:`run_task`);
``prinet experiment NAME --gather`` then writes the figures and the report from whatever has finished, naming what
is missing (:class:`~prinet.experiments.store.RunStore` with ``gather_only``).

Several tasks share the run store safely: a run is trained under an exclusive claim on its lock file
(:meth:`~prinet.experiments.store.RunStore.claim`, ``fcntl.flock``, which the kernel releases when the process
dies, however it dies), so two tasks never train the same run, and a task killed half-way leaves a run the next
task resumes from its ``last.ckpt``. A finished run is never trained again.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from prinet.config import from_dict, to_dict
from prinet.experiments.store import NO_NOISE, RunSpec, RunStore, stage1_specs
from prinet.preprocess.dataset import NoiseConfig
from prinet.storage import read_versioned_json, write_json
from prinet.train.config import DEFAULT_HARDWARE, HardwareConfig

log = logging.getLogger("prinet.experiments")
FORMAT, VERSION = "prinet-experiment-plan", 1


@dataclass(frozen=True)
class PlannedTask:
    """One run of a plan: its store key, spec, the indices of the runs it needs, its wave, its evaluations."""

    index: int
    key: str
    spec: RunSpec
    needs: tuple[int, ...]
    wave: int
    evaluations: tuple[NoiseConfig, ...]


@dataclass(frozen=True)
class Plan:
    """A plan file: the experiments, the settings that rebuild the run store, and the tasks."""

    experiments: tuple[str, ...]
    out: Path
    profile: str
    cache: Path
    max_steps: int | None
    tasks: tuple[PlannedTask, ...]

    def store(self, hardware: HardwareConfig = DEFAULT_HARDWARE) -> RunStore:
        """The plan's run store, training on ``hardware`` (a task's own: it does not change a run's key)."""
        from prinet.experiments.runner import Settings, open_store

        settings = Settings(
            profile=self.profile, max_steps=self.max_steps, cache=self.cache, hardware=hardware
        )
        return open_store(self.out, settings, self.cache)


def plan_tasks(names: list[str], settings, store: RunStore) -> list[PlannedTask]:
    """The distinct runs of experiments ``names`` as tasks, in an order that respects their dependencies."""
    from prinet.experiments import experiment
    from prinet.experiments.plan import planned_runs

    runs = planned_runs(names, settings, store)
    evals: dict[RunSpec, list[NoiseConfig]] = {}
    for name in names:
        for s, noise in experiment(name).needs(settings):
            got = evals.setdefault(store.canonical(s), [])
            if noise not in got:
                got.append(noise)
    wave: dict[RunSpec, int] = {}
    for s in runs:  # a run's stage-1 runs come before it
        wave[s] = 1 + max((wave[store.canonical(d)] for d in stage1_specs(s).values()), default=-1)
    ordered = sorted(runs, key=wave.__getitem__)  # stable: numbered wave by wave, so a wave is a range
    index = {s: i for i, s in enumerate(ordered)}
    return [
        PlannedTask(
            i,
            store.key(s),
            s,
            tuple(index[store.canonical(d)] for d in stage1_specs(s).values()),
            wave[s],
            tuple(evals.get(s, ())),
        )
        for i, s in enumerate(ordered)
    ]


def write_plan(path: str | Path, names: list[str], settings, out: Path, store: RunStore) -> list[PlannedTask]:
    """Write the plan of experiments ``names`` (their run store under ``out``) to ``path``; returns its tasks."""
    tasks = plan_tasks(names, settings, store)
    write_json(
        path,
        {
            "format": FORMAT,
            "version": VERSION,
            "experiments": list(names),
            "out": str(Path(out).resolve()),
            "profile": settings.profile,
            "cache": str(Path(store.config.cache).resolve()),
            "max_steps": settings.max_steps,
            "tasks": [
                {
                    "index": t.index,
                    "key": t.key,
                    "spec": to_dict(t.spec),
                    "needs": list(t.needs),
                    "wave": t.wave,
                    "evaluations": [to_dict(n) for n in t.evaluations],
                }
                for t in tasks
            ],
        },
    )
    return tasks


def read_plan(path: str | Path) -> Plan:
    """A plan written by :func:`write_plan`; a missing, foreign or malformed file is one error naming it."""
    path = Path(path)
    data = read_versioned_json(path, FORMAT, VERSION)
    try:
        tasks = tuple(
            PlannedTask(
                int(t["index"]),
                str(t["key"]),
                from_dict(RunSpec, t["spec"], f"{path}: tasks[{i}].spec"),
                tuple(int(j) for j in t["needs"]),
                int(t["wave"]),
                tuple(from_dict(NoiseConfig, n, f"{path}: tasks[{i}]") for n in t["evaluations"]),
            )
            for i, t in enumerate(data["tasks"])
        )
        plan = Plan(
            tuple(data["experiments"]),
            Path(data["out"]),
            str(data["profile"]),
            Path(data["cache"]),
            data["max_steps"],
            tasks,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: not a valid experiment plan ({type(exc).__name__}: {exc})") from None
    if [t.index for t in tasks] != list(range(len(tasks))):
        raise ValueError(f"{path}: tasks must be numbered 0..{len(tasks) - 1} in order")
    return plan


def run_task(plan: Plan, index: int, hardware: HardwareConfig = DEFAULT_HARDWARE) -> Path:
    """Train task ``index`` of ``plan`` on ``hardware`` (refused while a run it needs is unfinished), then its
    evaluations."""
    if not 0 <= index < len(plan.tasks):
        raise ValueError(f"--index {index}: the plan has tasks 0..{len(plan.tasks) - 1}")
    task = plan.tasks[index]
    store = plan.store(hardware)
    if store.key(task.spec) != task.key:
        raise ValueError(
            f"task {index}: the run store now names it {store.key(task.spec)}, the plan {task.key} (the code's "
            "recipe or the cache changed since the plan was written); write the plan again"
        )
    waiting = [plan.tasks[j].key for j in task.needs if not store.finished(plan.tasks[j].spec)]
    if waiting:
        raise ValueError(
            f"task {index} ({task.key}) needs unfinished runs {', '.join(waiting)}: schedule it after their "
            f"wave (its wave is {task.wave})"
        )
    run = store.train(task.spec)
    for noise in task.evaluations or (NO_NOISE,):
        store.evaluate(task.spec, noise)
    log.info("task %d: %s done (%s)", index, task.key, "trained" if store.trained else "already finished")
    return run


__all__ = ["Plan", "PlannedTask", "plan_tasks", "read_plan", "run_task", "write_plan"]
