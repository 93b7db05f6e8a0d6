"""The planner: every distinct run the chosen experiments need, with an estimated time, before anything trains.

Estimates are the measured seconds per stage of 400 steps on this 2-core CPU (idle machine, the quick
profile's 64-px inputs, :data:`SECONDS_PER_400_STEPS`), scaled to the planned ``max_steps`` (``fusion_max_steps``
for the stage-2 runs), plus
:data:`EVAL_S` per evaluation and the data steps; a run already finished in the store costs nothing.
Variants marked *estimated* there were not timed on their own and are scaled from a timed relative.
"""

from __future__ import annotations

from dataclasses import dataclass

from prinet.experiments.store import RunSpec, RunStore, with_stage1
from prinet.models import variant

#: Seconds on the reference 2-core machine (the one that timed Image Only at 160 s), quick profile, 400 steps
#: (docs/experiments.md). Stage 2 trains over frozen branches with the stereo encoder encoded once per sample:
#: its entries and Depth Only's were timed on a slower CPU (Image Only 442 s, Depth Only 286 s, PRI-Net and
#: prinet_gated stage 2 135-155 s) and scaled by that CPU's Image Only ratio (160 / 442); others as noted.
SECONDS_PER_400_STEPS = {
    "image_only": 160.0,
    "depth_only": 105.0,
    "prinet": 55.0,
    "prinet_gated": 55.0,
    "image_only_roi": 160.0,  # estimated: image_only without the box MLP
    "image_only_masked_full": 100.0,  # estimated: one ResNet18 view instead of two
    "prinet_mlp": 55.0,  # estimated: prinet with an MLP in place of the VIB
    "simple_concat": 55.0,  # estimated: prinet's frozen branches, a smaller head
    "prinet_pointnet": 80.0,  # estimated: prinet's frozen image branch, a PointNet trained from scratch
}
EVAL_S = 10.0
SIMULATE_S_PER_FLIGHT_S = 110.0 / (120 * 6.0)  # 110 s for the demo's 120 x 6 s flights
PREPROCESS_S = 15.0


@dataclass(frozen=True)
class PlannedRun:
    spec: RunSpec
    key: str
    evaluations: int
    finished: bool
    train_s: float | None  # None: trained by epochs (no step budget to scale)


def planned_runs(names: list[str], settings, store: RunStore) -> list[RunSpec]:
    """The distinct runs (canonical specs, stage-1 runs first) that experiments ``names`` need."""
    from prinet.experiments import experiment

    specs = [store.canonical(s) for name in names for s, _ in experiment(name).needs(settings)]
    return list(dict.fromkeys(store.canonical(s) for s in with_stage1(specs)))


def plan(names: list[str], settings, store: RunStore) -> list[PlannedRun]:
    from prinet.experiments import experiment

    evals: dict[RunSpec, set] = {}
    for name in names:
        for s, noise in experiment(name).needs(settings):
            evals.setdefault(store.canonical(s), set()).add(noise)
    train = store.config.train
    folds = train.n_folds if store.config.cv else 1
    out = []
    for s in planned_runs(names, settings, store):
        done = store.finished(s)
        steps = train.fusion_max_steps if variant(s.model).stage1 else train.max_steps
        cost = None if steps == -1 else SECONDS_PER_400_STEPS.get(s.model, 160.0) * steps / 400.0 * folds
        out.append(PlannedRun(s, store.key(s), len(evals.get(s, ())), done, 0.0 if done else cost))
    return out


def describe_plan(names: list[str], settings, store: RunStore, data_ready: bool) -> tuple[str, float | None]:
    """The printed plan (one line per run) and the estimated total seconds (``None`` if not estimable)."""
    runs = plan(names, settings, store)
    lines = [f"{'#':>3s}  {'run':<52s} {'evals':>5s} {'train':>8s}"]
    total: float | None = 0.0
    for i, r in enumerate(runs, 1):
        t = "done" if r.finished else ("epochs" if r.train_s is None else f"{r.train_s:6.0f} s")
        lines.append(f"{i:3d}  {r.key:<52s} {r.evaluations:5d} {t:>8s}")
        if r.train_s is None:
            total = None
        elif total is not None:
            total += r.train_s
    n_evals = sum(r.evaluations for r in runs)
    data_s = (
        0.0
        if data_ready
        else settings.sequences * settings.duration_s * SIMULATE_S_PER_FLIGHT_S + PREPROCESS_S
    )
    if total is not None:
        total += n_evals * EVAL_S + data_s
    trained = sum(not r.finished for r in runs)
    lines.append(
        f"{len(runs)} distinct runs ({trained} to train, {len(runs) - trained} finished), {n_evals} evaluations; "
        + (
            f"estimated {total / 3600:.2f} h on the 2-core CPU (training, {n_evals} x {EVAL_S:.0f} s evaluations, "
            f"data {data_s:.0f} s)"
            if total is not None
            else "time not estimated: the profile trains by epochs with early stopping (GPU)"
        )
    )
    return "\n".join(lines), total
