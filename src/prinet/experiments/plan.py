"""The planner: every distinct run the chosen experiments need, with an estimated time, before anything trains.

Estimates are the measured seconds per stage of 400 steps on this 2-core CPU (idle machine, the quick
profile's 64-px inputs, :data:`SECONDS_PER_400_STEPS`), scaled to the planned ``max_steps`` (``fusion_max_steps``
for the stage-2 runs), plus
:data:`EVAL_S` per evaluation and the data steps; a run already finished in the store costs nothing.
Variants marked *estimated* there were not timed on their own and are scaled from a timed relative.

A device reference (``bench/model.py --reference FILE``: forward+backward and forward samples/s of every variant
at both profiles, measured once on the machine that will train) replaces that table (:class:`DeviceReference`,
``prinet experiment ... --dry-run --reference FILE``): a run then costs its steps x batch size / its variant's
training rate per fold, an evaluation its test samples / the forward rate, and a run trained by epochs (the
paper profile) at most ``max_epochs`` epochs of its training samples (early stopping ends it sooner). A stage-2
run over frozen branches (``freeze_copied``) encodes each training sample once: its training samples at the
forward rate (its fusion head's steps cost next to nothing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from prinet.experiments.store import RunSpec, RunStore, with_stage1
from prinet.models import variant
from prinet.storage import read_versioned_json, write_json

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


REFERENCE_FORMAT, REFERENCE_VERSION = "prinet-device-reference", 1


@dataclass(frozen=True)
class DeviceReference:
    """Samples per second of each variant on one device: ``train`` (forward+backward) and ``forward``, as
    ``{profile: {variant: samples/s}}`` (``bench/model.py --reference FILE`` writes it)."""

    device: str
    train: dict[str, dict[str, float]]
    forward: dict[str, dict[str, float]]

    def rate(self, kind: str, profile: str, model: str) -> float:
        rates = getattr(self, kind).get(profile, {})
        if model not in rates:
            raise ValueError(
                f"device reference ({self.device}): no {kind} rate of {model!r} at the {profile} profile "
                f"(measured: {', '.join(rates) or 'none'}); run bench/model.py --reference with that variant"
            )
        return rates[model]


def write_reference(path: str | Path, device: str, rows: list[dict]) -> None:
    """The reference of ``bench/model.py``'s rows (each with ``profile``, ``variant``, ``train_samples_s``,
    ``fwd_samples_s``)."""
    by = {"train": {}, "forward": {}}
    for r in rows:
        by["train"].setdefault(r["profile"], {})[r["variant"]] = float(r["train_samples_s"])
        by["forward"].setdefault(r["profile"], {})[r["variant"]] = float(r["fwd_samples_s"])
    write_json(path, {"format": REFERENCE_FORMAT, "version": REFERENCE_VERSION, "device": device, **by})


def read_reference(path: str | Path) -> DeviceReference:
    """A reference written by :func:`write_reference`; a missing or malformed one is one error naming it."""
    data = read_versioned_json(path, REFERENCE_FORMAT, REFERENCE_VERSION)
    try:
        ref = DeviceReference(
            str(data["device"]),
            {p: {v: float(x) for v, x in r.items()} for p, r in data["train"].items()},
            {p: {v: float(x) for v, x in r.items()} for p, r in data["forward"].items()},
        )
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"{path}: not a valid device reference ({type(exc).__name__}: {exc})") from None
    if any(x <= 0 for part in (ref.train, ref.forward) for r in part.values() for x in r.values()):
        raise ValueError(f"{path}: every rate must be > 0 samples/s")
    return ref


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


def cache_samples(store: RunStore) -> int | None:
    """Samples of the store's cache, or ``None`` before it is built."""
    from prinet.preprocess.cache import MANIFEST, Cache

    return len(Cache(store.config.cache)) if (Path(store.config.cache) / MANIFEST).is_file() else None


def plan(
    names: list[str], settings, store: RunStore, reference: DeviceReference | None = None
) -> list[PlannedRun]:
    from prinet.experiments import experiment

    evals: dict[RunSpec, set] = {}
    for name in names:
        for s, noise in experiment(name).needs(settings):
            evals.setdefault(store.canonical(s), set()).add(noise)
    train = store.config.train
    folds = train.n_folds if store.config.cv else 1
    samples = cache_samples(store) if reference is not None else None
    out = []
    for s in planned_runs(names, settings, store):
        done = store.finished(s)
        steps = train.fusion_max_steps if variant(s.model).stage1 else train.max_steps
        if reference is not None:
            train_part = (
                None if samples is None else samples * (1 - train.test_fraction) * (1 - 1 / train.n_folds)
            )
            if variant(s.model).stage1 and train.freeze_copied and train_part is not None:
                # frozen branches encode each training sample once; the small fusion head costs next to nothing
                cost = train_part / reference.rate("forward", settings.profile, s.model) * folds
            else:
                if steps == -1 and train_part is not None:  # at most max_epochs epochs of the training part
                    steps = train.max_epochs * math.ceil(train_part / train.batch_size)
                rate = reference.rate("train", settings.profile, s.model)
                cost = None if steps == -1 else steps * train.batch_size / rate * folds
        else:
            cost = None if steps == -1 else SECONDS_PER_400_STEPS.get(s.model, 160.0) * steps / 400.0 * folds
        out.append(PlannedRun(s, store.key(s), len(evals.get(s, ())), done, 0.0 if done else cost))
    return out


def evaluation_seconds(
    run: PlannedRun, settings, store: RunStore, reference: DeviceReference | None
) -> float:
    """One evaluation of ``run``: :data:`EVAL_S`, or its test samples at the reference's forward rate."""
    samples = cache_samples(store) if reference is not None else None
    if samples is None:
        return EVAL_S
    rate = reference.rate("forward", settings.profile, run.spec.model)
    return samples * store.config.train.test_fraction / rate


def describe_plan(
    names: list[str], settings, store: RunStore, data_ready: bool, reference: DeviceReference | None = None
) -> tuple[str, float | None]:
    """The printed plan (one line per run) and the estimated total seconds (``None`` if not estimable), on this
    CPU's table or on ``reference``'s device."""
    runs = plan(names, settings, store, reference)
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
    eval_s = sum(r.evaluations * evaluation_seconds(r, settings, store, reference) for r in runs)
    data_s = (
        0.0
        if data_ready
        else settings.sequences * settings.duration_s * SIMULATE_S_PER_FLIGHT_S + PREPROCESS_S
    )
    if total is not None:
        total += eval_s + data_s
    trained = sum(not r.finished for r in runs)
    where = "the 2-core CPU" if reference is None else f"{reference.device} (device reference)"
    bound = "at most " if reference is not None and store.config.train.max_steps == -1 else ""
    lines.append(
        f"{len(runs)} distinct runs ({trained} to train, {len(runs) - trained} finished), {n_evals} evaluations; "
        + (
            f"estimated {bound}{total / 3600:.2f} h on {where} (training, {n_evals} evaluations {eval_s:.0f} s, "
            f"data {data_s:.0f} s)"
            if total is not None
            else "time not estimated: the profile trains by epochs with early stopping (give --reference, "
            "measured on the training device by bench/model.py, and --cache)"
        )
    )
    return "\n".join(lines), total
