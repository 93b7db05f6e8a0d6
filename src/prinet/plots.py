"""Figures, drawn only from result numbers (never from models or caches): the demo's, the benchmarks' and the
experiments'.

Per-axis RMSE bars with the geometric floor beside the models, learning curves with the baselines as horizontal
lines, and one line per estimator against a swept value. Matplotlib runs headless (the Agg backend) and is
imported on first use; every figure is written atomically as PNG (:mod:`prinet.storage`), so a reader never
sees half a file.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from prinet.storage import atomic_path

AXES = ("x", "y", "z", "mean")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path) -> None:
    """Write ``fig`` to ``path`` as PNG, atomically, and close it."""
    plt = _pyplot()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def plot_rmse(
    rows: Mapping[str, Mapping[str, float]], path: str | Path, title: str = "prinet demo: per-axis test RMSE"
) -> None:
    """Grouped bars of per-axis and mean RMSE (``rows``: ``{name: {"x", "y", "z", "mean"}}`` metres), log scale
    so that the floor and the ceiling fit on one chart."""
    names = list(rows)
    width = 0.8 / len(names)
    fig, ax = _pyplot().subplots(figsize=(8.5, 4), dpi=120)
    for i, name in enumerate(names):
        offset = (i - (len(names) - 1) / 2) * width
        ax.bar(np.arange(len(AXES)) + offset, [rows[name][a] for a in AXES], width, label=name)
    ax.set_xticks(np.arange(len(AXES)), ["X", "Y", "Z", "mean"])
    ax.set_ylabel("test RMSE [m] (log scale)")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))  # beside the bars, never over them
    save_figure(fig, path)


def plot_curves(
    curves: Mapping[str, Sequence[tuple[int, float]]],
    lines: Mapping[str, float],
    path: str | Path,
    title: str,
) -> None:
    """Validation RMSE (metres) against training step per model, with constant ``lines`` (the baselines)."""
    fig, ax = _pyplot().subplots(figsize=(7, 4), dpi=120)
    for name, points in curves.items():
        if points:
            steps, values = zip(*points)
            ax.plot(steps, values, marker=".", label=name)
    for i, (name, value) in enumerate(lines.items()):
        ax.axhline(value, color=f"C{len(curves) + i}", linestyle="--", linewidth=1, label=f"{name} (test)")
    ax.set_xlabel("training step (per stage)")
    ax.set_ylabel("validation mean per-axis RMSE [m]")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def plot_series(
    x: Sequence[float],
    series: Mapping[str, Sequence[float]],
    path: str | Path,
    xlabel: str,
    ylabel: str,
    title: str,
) -> None:
    """One line per estimator over the swept values ``x``."""
    fig, ax = _pyplot().subplots(figsize=(7, 4), dpi=120)
    for name, values in series.items():
        ax.plot(x, values, marker="o", label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize=8)
    save_figure(fig, path)


__all__ = ["plot_curves", "plot_rmse", "plot_series", "save_figure"]
