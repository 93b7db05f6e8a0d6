"""The regime table: how every estimator fares clean, under the paper's interference and on empty depth views.

Estimators: a two-stage PRI-Net run and its two stage-1 runs (Image Only, Depth Only: ``RUN/stage1/...``) and
the geometric baselines (``lidar_cluster``, ``box_fit``, fitted on the run's train part). Regimes: ``clean``
(no interference, the samples with a LiDAR point), ``m20_r0.1`` / ``m40_r0.2`` (Table II: a 20 / 40 px square
per crop, each point dropped with probability 0.1 / 0.2) and ``r0.9`` (points dropped with probability 0.9),
on the same samples, each split into ``kept`` (>= 1 point left) and ``emptied`` (none left); ``all`` (no
interference, every test sample) split into ``with_points`` / ``no_points``. Each cell names the best estimator
other than PRI-Net and PRI-Net's RMSE over it (mean and per axis); several runs (seeds) combine into the mean
and std per cell (:func:`mean_table`), the best other and the ratios then those of the means.

``bench/regimes.py`` prints and plots it for any runs; ``prinet demo`` reports it for its run.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prinet.preprocess.cache import Cache
from prinet.preprocess.dataset import NoiseConfig
from prinet.train.baselines import fit_baselines, predict_baselines
from prinet.train.checkpoint import load_model
from prinet.train.data import part_indices
from prinet.train.evaluate import eval_tag, predict_m, run_answers
from prinet.train.metrics import mean_std, rmse_per_axis
from prinet.train.records import read_run_record

log = logging.getLogger(__name__)

OURS = "PRI-Net"
NETWORKS = {OURS: ".", "Image Only": "stage1/image_only", "Depth Only": "stage1/depth_only"}
BASELINES = ("lidar_cluster", "box_fit")
ESTIMATORS = (*NETWORKS, *BASELINES)
AXES = ("x", "y", "z")
log = logging.getLogger("bench.regimes")


@dataclass(frozen=True)
class Regime:
    """One column of interference: its noise, whether it keeps the samples with no LiDAR point, and the
    names of its two parts (>= 1 point left, none left; ``None``: not split)."""

    noise: NoiseConfig
    every_sample: bool = False
    parts: tuple[str, str] | None = ("kept", "emptied")


REGIMES = {
    "clean": Regime(NoiseConfig(), parts=None),
    "m20_r0.1": Regime(NoiseConfig(mask_size_px=20, mask_ratio=0.1)),
    "m40_r0.2": Regime(NoiseConfig(mask_size_px=40, mask_ratio=0.2)),
    "r0.9": Regime(NoiseConfig(mask_ratio=0.9)),
    "all": Regime(NoiseConfig(), every_sample=True, parts=("with_points", "no_points")),
}
#: One factor at a time (``bench/regimes.py --full``): occlusion alone, signal loss alone, and Table II's other two
#: cells, on the samples with a point.
FACTORS = {
    "m20": Regime(NoiseConfig(mask_size_px=20), parts=None),
    "m40": Regime(NoiseConfig(mask_size_px=40), parts=None),
    "r0.1": Regime(NoiseConfig(mask_ratio=0.1)),
    "r0.2": Regime(NoiseConfig(mask_ratio=0.2)),
    "m20_r0.2": Regime(NoiseConfig(mask_size_px=20, mask_ratio=0.2)),
    "m40_r0.1": Regime(NoiseConfig(mask_size_px=40, mask_ratio=0.1)),
}


def rmse_axes(pred: np.ndarray, target: np.ndarray) -> dict[str, float]:
    """Per-axis RMSE and their mean, metres. Shapes: pred, target (N, 3), N >= 1."""
    per_axis = rmse_per_axis(pred, target)
    return {**dict(zip(AXES, map(float, per_axis))), "mean": float(per_axis.mean())}


def compare(rmse: dict[str, dict[str, float]]) -> dict:
    """The best estimator other than PRI-Net (lowest mean RMSE), PRI-Net's RMSE over it (``ratio``), over the
    lowest other on each axis (``ratio_axes``), and whether PRI-Net is lowest on all three axes."""
    others = [e for e in rmse if e != OURS]
    best = min(others, key=lambda e: rmse[e]["mean"])
    ratio_axes = {a: rmse[OURS][a] / min(rmse[e][a] for e in others) for a in AXES}
    return {
        "best_other": best,
        "ratio": rmse[OURS]["mean"] / rmse[best]["mean"],
        "ratio_axes": ratio_axes,
        "lowest_on_all_axes": all(r < 1 for r in ratio_axes.values()),
    }


def _cell(preds: dict[str, np.ndarray], target: np.ndarray) -> dict:
    """Count, every estimator's RMSE and the comparison on one set of samples (only the count when empty)."""
    if len(target) == 0:
        return {"count": 0}
    rmse = {e: rmse_axes(p, target) for e, p in preds.items()}
    return {"count": len(target), "rmse_m": rmse, **compare(rmse)}


def regime_table(
    preds: dict[str, dict[str, np.ndarray]],
    target: np.ndarray,
    n_points_by_regime: dict[str, np.ndarray],
    samples_by_regime: dict[str, np.ndarray],
    regimes: dict[str, Regime] = REGIMES,
) -> dict:
    """One run's table: per regime the cell of its samples and, split by the points left, of its two parts.

    ``preds[estimator][regime]`` (N_r, 3) positions of the regime's samples ``samples_by_regime[regime]``
    (N_r,) rows of ``target`` (N, 3); ``n_points_by_regime[regime]`` (N_r,) LiDAR points each kept under the
    regime's noise. Returns ``{regime: {"count", "rmse_m": {estimator: {x, y, z, mean}}, "best_other",
    "ratio", "ratio_axes", "lowest_on_all_axes", "parts": {part: the same}}}``.
    """
    table = {}
    for name, regime in regimes.items():
        rows, left = samples_by_regime[name], n_points_by_regime[name]
        if len(left) != len(rows):
            raise ValueError(f"regime {name}: {len(left)} points-left counts for {len(rows)} samples")
        of = {e: p[name] for e, p in preds.items()}
        table[name] = _cell(of, target[rows])
        if regime.parts:
            table[name]["parts"] = {
                part: _cell({e: p[mask] for e, p in of.items()}, target[rows][mask])
                for part, mask in zip(regime.parts, (left > 0, left == 0))
            }
    return table


def mean_table(tables: list[dict]) -> dict:
    """Runs' tables as one: each count and RMSE as ``{"mean", "std", "n"}`` over the runs where the cell holds
    samples, the best other and the ratios from the mean RMSEs."""

    def merge(cells: list[dict]) -> dict:
        full = [c for c in cells if c["count"]]
        out: dict = {"count": mean_std([c["count"] for c in cells])}
        if full:
            out["rmse_m"] = {
                e: {a: mean_std([c["rmse_m"][e][a] for c in full]) for a in (*AXES, "mean")}
                for e in full[0]["rmse_m"]
            }
            out.update(compare({e: {a: v["mean"] for a, v in r.items()} for e, r in out["rmse_m"].items()}))
        if "parts" in cells[0]:
            out["parts"] = {p: merge([c["parts"][p] for c in cells]) for p in cells[0]["parts"]}
        return out

    return {name: merge([t[name] for t in tables]) for name in tables[0]}


def check_run(run: Path) -> None:
    """A two-stage PRI-Net run: its stage-1 runs must be there (one error naming the first missing folder)."""
    for sub in NETWORKS.values():
        if not (run / sub).is_dir():
            raise ValueError(f"{run / sub}: no such folder (expected a two-stage PRI-Net run)")
        if not (run / sub / "best.ckpt").is_file():
            raise ValueError(f"{run / sub}: no best.ckpt (the run has not finished)")


def predict_run(
    run: Path, cache: Cache, split: str, regimes: dict[str, Regime] = REGIMES, device: str = "cpu"
) -> tuple:
    """Every estimator's positions under every regime for ``run``'s ``split`` part of ``cache``; the arguments of
    :func:`regime_table` but ``regimes``: ``(preds, target, n_points_by_regime, samples_by_regime)``."""
    from prinet.train.fit import resolve_model_config

    check_run(run)
    record = read_run_record(run)
    indices = part_indices(cache, record.split, split)
    if len(indices) == 0:
        raise ValueError(f"{cache.root}: {run}'s {split} sequences hold no labelled samples")
    target = cache.target[indices].astype(np.float64)
    every, with_points = np.arange(len(indices)), np.flatnonzero(cache.column("n_points")[indices] > 0)
    samples = {name: every if r.every_sample else with_points for name, r in regimes.items()}
    rows_by_noise: dict[NoiseConfig, np.ndarray] = {}  # each noise predicted once, on the rows it needs
    for name, r in regimes.items():
        rows_by_noise[r.noise] = np.union1d(rows_by_noise.get(r.noise, samples[name]), samples[name])

    train = part_indices(cache, record.split, "train")
    cluster = fit_baselines(cache, train)
    by_noise: dict[NoiseConfig, dict[str, np.ndarray]] = {}
    for noise, rows in rows_by_noise.items():
        t0 = time.perf_counter()
        by_noise[noise] = predict_baselines(cluster, cache, indices[rows], noise)
        log.info(
            "  baselines %s: %d samples (%.1f s)", eval_tag(split, noise), len(rows), time.perf_counter() - t0
        )
    for name, sub in NETWORKS.items():
        stage = run / sub
        stage_record = read_run_record(stage)
        if not np.array_equal(part_indices(cache, stage_record.split, split), indices):
            raise ValueError(f"{stage}: its {split} samples are not {run}'s; not the same two-stage run")
        resolve_model_config(cache, stage_record.model.config)  # other crop/depth sizes or channels: an error
        loaded = load_model(stage / "best.ckpt")
        for noise, rows in rows_by_noise.items():
            t0 = time.perf_counter()
            if name == OURS:  # what its client answers (its empty views by their flight's box line)
                empty = by_noise[noise]["n_points"] == 0
                pred = run_answers(
                    run, loaded, cache, train, indices[rows], empty, noise, device=device
                ).position
            else:
                pred = predict_m(loaded, cache, indices[rows], noise, device=device)
            by_noise[noise][name] = pred
            tag, wall = eval_tag(split, noise), time.perf_counter() - t0
            log.info("  %s %s: %d samples (%.1f s)", name, tag, len(rows), wall)

    preds: dict[str, dict[str, np.ndarray]] = {e: {} for e in ESTIMATORS}
    n_points = {}
    for name, r in regimes.items():
        at = np.searchsorted(rows_by_noise[r.noise], samples[name])  # the regime's rows in the noise's
        for e in ESTIMATORS:
            preds[e][name] = by_noise[r.noise][e][at]
        n_points[name] = by_noise[r.noise]["n_points"][at]
    return preds, target, n_points, samples


def format_table(table: dict, title: str) -> str:
    """Markdown-like rows: regime (and its parts) | every estimator | best other | ratio | ratio x/y/z."""

    def fmt(v) -> str:
        return f"{v['mean']:.3f} ± {v['std']:.3f}" if isinstance(v, dict) else f"{v:.3f}"

    lines = [title, " | ".join(["regime", "n", *ESTIMATORS, "best other", "ratio", "ratio x/y/z"])]
    for name, cell in table.items():
        for label, c in [(name, cell), *((f"  {name} {p}", pc) for p, pc in cell.get("parts", {}).items())]:
            count = c["count"]["mean"] if isinstance(c["count"], dict) else c["count"]
            if "rmse_m" not in c:
                lines.append(" | ".join([label, f"{count:g}", *["-"] * (len(ESTIMATORS) + 3)]))
                continue
            axes = "/".join(f"{c['ratio_axes'][a]:.2f}" for a in AXES)
            cells = [fmt(c["rmse_m"][e]["mean"]) for e in ESTIMATORS]
            lines.append(
                " | ".join([label, f"{count:g}", *cells, c["best_other"], f"{c['ratio']:.2f}", axes])
            )
    return "\n".join(lines)


def run_regimes(
    run: str | Path, cache: str | Path | None = None, split: str = "test", device: str = "cpu"
) -> dict:
    """The :func:`regime_table` of two-stage run ``run`` on ``cache`` (default: the run's training cache)."""
    run = Path(run)
    cache_obj = Cache(cache if cache is not None else read_run_record(run).data.cache)
    preds, target, n_points, samples = predict_run(run, cache_obj, split, device=device)
    return regime_table(preds, target, n_points, samples)
