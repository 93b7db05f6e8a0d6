"""One figure per flight of a scored results CSV: x, y, z against time, the truth, the frames' own estimates
with their sigma band, and the answers (the track). Drawn from the CSV, its side file and the labels only."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prinet.data.results import ResultRow
from prinet.plots import _pyplot, save_figure


def plot_flights(rows: list[ResultRow], labels: dict, detail, folder: str | Path) -> list[Path]:
    """``folder/<sequence>.png`` (:func:`plot_flight`) for every labelled sequence with answers; the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, lab in labels.items():
        if plot_flight(name, rows, lab, detail, folder / f"{name}.png"):
            written.append(folder / f"{name}.png")
    return written


def plot_flight(name: str, rows: list[ResultRow], lab, detail, path: str | Path) -> bool:
    """Flight ``name``'s truth (``lab``: :class:`~prinet.score.Labels`), the frames' estimates ± sigma (from the
    side file ``detail``, when given) and the answers ``rows``, to ``path``; False when it has no answer."""
    mine = sorted((r for r in rows if r.sequence == name), key=lambda r: r.timestamp)
    if not mine:
        return False
    t0 = float(lab.t[0])
    fig, axes = _pyplot().subplots(3, 1, figsize=(9, 6.5), dpi=110, sharex=True)
    t_rows = np.asarray([r.timestamp for r in mine]) - t0
    p_rows = np.asarray([r.position for r in mine], np.float64)
    d = _detail_of(detail, name)
    for i, (ax, axis) in enumerate(zip(axes, "xyz")):
        ax.plot(lab.t - t0, lab.position[:, i], color="black", lw=1.2, label="truth")
        if d is not None:
            t_d, fp, fs = d
            ok = np.isfinite(fp[:, i])
            ax.errorbar(t_d[ok] - t0, fp[ok, i], yerr=fs[ok, i], fmt=".", ms=3, lw=0.6, alpha=0.6,
                        color="tab:orange", label="frame estimate ± sigma")  # fmt: skip
        ax.plot(t_rows, p_rows[:, i], color="tab:blue", lw=1.0, label="answer (track)")
        ax.set_ylabel(f"{axis} [m]")
    axes[0].set_title(f"{name}: truth, per-frame estimates, track")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("time since the first label [s]")
    save_figure(fig, path)
    return True


def _detail_of(detail, name: str):
    if detail is None:
        return None
    idx = np.flatnonzero(np.asarray(detail.sequence, object) == name)
    if not len(idx):
        return None
    return detail.t[idx], detail.frame_position[idx], detail.frame_sigma[idx]
