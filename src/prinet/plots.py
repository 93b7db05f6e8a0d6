"""Figures, drawn only from result numbers (never from models or caches): the demo's and the experiments'.

Matplotlib runs headless (the Agg backend) and is imported on first use; every figure is written
atomically as PNG (:mod:`prinet.storage`), so a reader never sees half a file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prinet.storage import atomic_path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path) -> None:
    """Write ``fig`` to ``path`` as PNG, atomically, and close it."""
    plt = _pyplot()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def plot_rmse(
    rows: dict[str, dict], path: str | Path, title: str = "prinet demo: per-axis test RMSE"
) -> None:
    """Grouped bar chart of per-axis RMSE per model (``rows``: ``{model: {"x", "y", "z", "mean"}}`` metres)."""
    names, axes = list(rows), ("x", "y", "z", "mean")
    width = 0.8 / len(names)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    for i, name in enumerate(names):
        ax.bar(
            np.arange(len(axes)) + (i - (len(names) - 1) / 2) * width,
            [rows[name][a] for a in axes],
            width,
            label=name,
        )
    ax.set_xticks(np.arange(len(axes)), ["X", "Y", "Z", "mean"])
    ax.set_ylabel("test RMSE [m]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


__all__ = ["plot_rmse", "save_figure"]
