"""Figures drawn only from result numbers (JSON-ready dicts), written atomically as PNG.

Shared by ``prinet demo``, ``bench/accuracy.py`` and the experiments: per-axis RMSE bars with the geometric
floor beside the models, learning curves with the baselines as horizontal lines, and one curve per estimator
against a swept value.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

AXES = ("x", "y", "z", "mean")


def _figure(size=(7, 4)):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=size, dpi=120)
    return plt, fig, ax


def _save(plt, fig, path: Path) -> None:
    path = Path(path)
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def plot_rmse_bars(rows: Mapping[str, Mapping[str, float]], path: Path, title: str) -> None:
    """Grouped bars of per-axis and mean RMSE (``rows[name][axis]``, metres), one group per axis."""
    import numpy as np

    plt, fig, ax = _figure()
    names = list(rows)
    width = 0.8 / len(names)
    for i, name in enumerate(names):
        offset = (i - (len(names) - 1) / 2) * width
        ax.bar(np.arange(len(AXES)) + offset, [rows[name][a] for a in AXES], width, label=name)
    ax.set_xticks(np.arange(len(AXES)), ["X", "Y", "Z", "mean"])
    ax.set_ylabel("test RMSE [m]")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize=8)
    _save(plt, fig, path)


def plot_curves(curves: Mapping[str, Sequence[tuple[int, float]]], lines: Mapping[str, float], path: Path,
                title: str) -> None:  # fmt: skip
    """Validation RMSE (metres) against training step per model, with constant ``lines`` (baselines)."""
    plt, fig, ax = _figure()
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
    _save(plt, fig, path)


def plot_series(x: Sequence[float], series: Mapping[str, Sequence[float]], path: Path, xlabel: str, ylabel: str,
                title: str) -> None:  # fmt: skip
    """One line per estimator over the swept values ``x``."""
    plt, fig, ax = _figure()
    for name, values in series.items():
        ax.plot(x, values, marker="o", label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize=8)
    _save(plt, fig, path)
