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


def plot_confusion(panels: Mapping[str, Mapping], path: str | Path, title: str) -> None:
    """One confusion matrix per panel (``panels``: ``{name: class_metrics result}``, see
    :func:`prinet.train.classify.class_metrics`): rows the true class, columns the predicted one, each cell
    shaded by its share of the row and labelled with its count; a ``none`` column where some answer named no
    class. The panel's title carries its accuracy."""
    fig, axes = _pyplot().subplots(1, len(panels), figsize=(4.2 * len(panels), 4), dpi=120, squeeze=False)
    for ax, (name, m) in zip(axes[0], panels.items()):
        names = [v["name"] or k for k, v in m["per_class"].items()]
        counts = np.asarray(m["confusion"], np.float64).reshape(len(names), len(names))  # (C, C)
        cols = names
        if any(m["no_class"]):
            counts = np.concatenate([counts, np.asarray(m["no_class"], np.float64)[:, None]], axis=1)
            cols = [*names, "none"]
        share = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
        ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
        for (i, j), n in np.ndenumerate(counts):
            colour = "white" if share[i, j] > 0.5 else "black"
            ax.text(j, i, f"{n:g}", ha="center", va="center", fontsize=7, color=colour)
        ax.set_xticks(np.arange(len(cols)), cols, rotation=45, ha="right", fontsize=7)
        ax.set_yticks(np.arange(len(names)), names, fontsize=7)
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        acc = "n/a" if m["accuracy"] is None else f"{100 * m['accuracy']:.1f} %"
        ax.set_title(f"{name}: {acc} of {m['count']}", fontsize=9)
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


__all__ = ["plot_confusion", "plot_curves", "plot_rmse", "plot_series", "save_figure"]


# --- experiments (prinet.experiments): each figure takes an experiment's metrics.json content and a path ---

BASELINE_STYLE = {"lidar_cluster": ("k", "--"), "box_fit": ("0.45", "-."), "train_mean": ("0.7", ":")}


def _baseline_lines(ax, values: Mapping[str, float], suffix: str = "") -> None:
    """The geometric floor and the training-mean ceiling as labelled horizontal lines."""
    for name, (colour, style) in BASELINE_STYLE.items():
        if values.get(name) is not None:
            ax.axhline(values[name], color=colour, linestyle=style, linewidth=1.2, label=f"{name}{suffix}")


def plot_model_bars(metrics: Mapping, path: str | Path, title: str, note: str | None = None) -> None:
    """Per-axis test RMSE bars of each model (mean over seeds, std as error bars) with the baselines as hatched
    grey bars beside them; log scale so the floor and the ceiling fit (``metrics``: a ``compare_models``
    block: ``models`` -> axis -> ``{"mean", "std"}``, ``baselines`` -> name -> axis -> metres)."""
    models, base = metrics["models"], metrics["baselines"]
    names = [*models, *(b for b in BASELINE_STYLE if b in base)]
    width = 0.8 / len(names)
    fig, ax = _pyplot().subplots(figsize=(9, 4.2), dpi=120)
    x = np.arange(len(AXES))
    for i, name in enumerate(names):
        offset = (i - (len(names) - 1) / 2) * width
        if name in models:
            means = [models[name][a]["mean"] for a in AXES]
            stds = [models[name][a]["std"] for a in AXES]
            ax.bar(x + offset, means, width, yerr=stds, capsize=2, label=name)
        else:
            colour = BASELINE_STYLE[name][0]
            ax.bar(
                x + offset,
                [base[name][a] for a in AXES],
                width,
                color=colour,
                hatch="//",
                edgecolor="white",
                label=f"{name} (baseline)",
            )
    ax.set_xticks(x, ["X", "Y", "Z", "mean"])
    ax.set_ylabel("test RMSE [m] (log scale)")
    ax.set_yscale("log")
    ax.set_title(title, fontsize=10)
    if note:
        ax.text(0.01, 0.98, note, transform=ax.transAxes, va="top", fontsize=8)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    save_figure(fig, path)


def plot_split(metrics: Mapping, path: str | Path, title: str) -> None:
    """Mean per-axis test RMSE per model under a sequence and a frame split, side by side, and each split's
    baselines (on that split's own test samples) as hatched bar pairs after them (``metrics``: the ``split``
    experiment's)."""
    splits = metrics["splits"]
    names = list(splits["sequence"]["models"])
    base = [b for b in BASELINE_STYLE if b in splits["sequence"]["baselines"]]
    fig, ax = _pyplot().subplots(figsize=(9, 4.2), dpi=120)
    x = np.arange(len(names) + len(base))
    for j, by in enumerate(("sequence", "frame")):
        block = splits[by]
        means = [block["models"][n]["mean"]["mean"] for n in names] + [
            block["baselines"][b]["mean"] for b in base
        ]
        stds = [block["models"][n]["mean"]["std"] for n in names] + [0.0] * len(base)
        bars = ax.bar(
            x + (j - 0.5) * 0.38, means, 0.38, yerr=stds, capsize=2, color=f"C{j}", label=f"split by {by}"
        )
        for bar in bars[len(names) :]:
            bar.set_hatch("//")
            bar.set_edgecolor("white")
    ax.set_xticks(x, names + [f"{b}\n(baseline)" for b in base], fontsize=8)
    ax.set_ylabel("test mean per-axis RMSE [m] (log scale)")
    ax.set_yscale("log")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    save_figure(fig, path)


def plot_k_sweep(metrics: Mapping, path: str | Path, title: str) -> None:
    """Mean per-axis test RMSE against latent width k per method (std over seeds as error bars), baselines
    as horizontal lines (``metrics``: the ``splat`` experiment's)."""
    ks = metrics["k"]
    fig, ax = _pyplot().subplots(figsize=(7.5, 4.2), dpi=120)
    for name, per_k in metrics["methods"].items():
        ax.errorbar(
            ks,
            [per_k[str(k)]["mean"]["mean"] for k in ks],
            [per_k[str(k)]["mean"]["std"] for k in ks],
            marker="o",
            capsize=3,
            label=name,
        )
    _baseline_lines(ax, {n: v["mean"] for n, v in metrics["baselines"].items() if isinstance(v, Mapping)})
    ax.set_xscale("log", base=2)
    ax.set_xticks(ks, [str(k) for k in ks])
    ax.set_xlabel("latent width k [values]")
    ax.set_ylabel("test mean per-axis RMSE [m] (log scale)")
    ax.set_yscale("log")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    save_figure(fig, path)


def plot_noise_table(metrics: Mapping, path: str | Path, title: str) -> None:
    """Table II as one panel per interference setting: IB and MLP against k (ours: solid, the paper's:
    dashed, hollow markers), baselines under the same interference as horizontal lines."""
    ks, labels = metrics["k"], list(metrics["table"])
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(labels), figsize=(3.2 * len(labels), 3.6), dpi=110, sharey=True)
    for ax, label in zip(np.atleast_1d(axes), labels):
        for i, model in enumerate(("IB", "MLP")):
            ours = metrics["table"][label][model]
            ax.errorbar(
                ks,
                [ours[str(k)]["mean"] for k in ks],
                [ours[str(k)]["std"] for k in ks],
                marker="o",
                color=f"C{i}",
                capsize=2,
                label=f"{model} (ours)",
            )
            paper = metrics["paper"][label][model]
            ax.plot(
                ks,
                [paper[str(k)] for k in ks],
                linestyle="--",
                marker="o",
                mfc="none",
                color=f"C{i}",
                label=f"{model} (paper)",
            )
        _baseline_lines(ax, metrics["baselines"][label])
        ax.set_xscale("log", base=2)
        ax.set_xticks(ks, [str(k) for k in ks])
        ax.set_xlabel("latent width k")
        ax.set_title(label, fontsize=8)
        ax.set_yscale("log")
    np.atleast_1d(axes)[0].set_ylabel("test mean per-axis RMSE [m] (log)")
    np.atleast_1d(axes)[-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


def plot_rate(metrics: Mapping, path: str | Path, title: str) -> None:
    """Test RMSE against payload bytes per frame: one line per series over its runs for each dtype (marker
    per dtype), baselines as horizontal lines (``metrics``: the ``rate`` experiment's)."""
    markers = {"f32": "o", "f16": "s", "i8": "^"}
    fig, ax = _pyplot().subplots(figsize=(8, 4.4), dpi=120)
    for i, (name, pts) in enumerate(metrics["series"].items()):
        for dtype in metrics["dtypes"]:
            xs = [p[dtype]["bytes_per_frame"] for p in pts]
            ys = [p[dtype]["rmse_m"]["mean"] for p in pts]
            ax.plot(
                xs,
                ys,
                marker=markers.get(dtype, "o"),
                color=f"C{i}",
                linestyle="-" if len(pts) > 1 else "",
                label=f"{name}, {dtype}",
            )
    _baseline_lines(ax, metrics["baselines"], " (no payload)")
    ax.set_xscale("log")
    ax.set_xlabel("payload: request message bytes per frame (log scale)")
    ax.set_ylabel("test mean per-axis RMSE [m] (log scale)")
    ax.set_yscale("log")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    save_figure(fig, path)


def plot_classify(metrics: Mapping, path: str | Path, title: str) -> None:
    """The classify experiment (:mod:`prinet.experiments.classify`) in three panels of test accuracy: per input
    and decision (bars, std over seeds; the non-learned baselines as lines), PRI-Net over k, and PRI-Net under
    Table II's interference (frame and flight decisions)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), dpi=110, gridspec_kw={"width_ratios": [1.4, 1, 1.4]})
    inputs = metrics["inputs"]
    decisions = list(next(iter(inputs.values())))
    width = 0.8 / len(decisions)
    x = np.arange(len(inputs))
    for i, d in enumerate(decisions):
        means = [100 * row[d]["mean"] for row in inputs.values()]
        stds = [100 * row[d]["std"] for row in inputs.values()]
        axes[0].bar(x + (i - (len(decisions) - 1) / 2) * width, means, width, yerr=stds, capsize=2, label=d)
    for j, (name, entry) in enumerate(metrics["baselines"].items()):
        axes[0].axhline(
            100 * entry["mean"], color="grey", linestyle=("--", ":")[j % 2], label=f"{name} classifier"
        )
    axes[0].set_xticks(x, list(inputs), fontsize=8)
    axes[0].set_ylabel("test accuracy [%]")
    axes[0].set_ylim(0, 100)
    axes[0].legend(fontsize=7)
    ks = metrics["k"]
    for d in ("frame", "flights"):
        rows = [metrics["by_k"][str(k)][d] for k in ks]
        axes[1].errorbar(
            ks,
            [100 * r["mean"] for r in rows],
            [100 * r["std"] for r in rows],
            marker="o",
            capsize=2,
            label=d,
        )
    axes[1].set_xscale("log", base=2)
    axes[1].set_xticks(ks, [str(k) for k in ks])
    axes[1].set_xlabel("latent size k")
    axes[1].set_ylim(0, 100)
    axes[1].legend(fontsize=7)
    noise = metrics["noise"]
    x = np.arange(len(noise))
    for i, d in enumerate(("frame", "flights")):
        axes[2].bar(x + (i - 0.5) * 0.4, [100 * r[d]["mean"] for r in noise.values()], 0.4, label=d)
    axes[2].set_xticks(x, [label.replace(", ", "\n") for label in noise], fontsize=7)
    axes[2].set_ylim(0, 100)
    axes[2].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    save_figure(fig, path)


__all__ += ["plot_classify", "plot_k_sweep", "plot_model_bars", "plot_noise_table", "plot_rate", "plot_split"]


def _si_bytes(n: float) -> str:
    """``n`` bytes in decimal units, as the paper prints them (``22.5 GB``, ``204.5 KB``)."""
    for unit in ("B", "KB", "MB", "GB"):
        if abs(n) < 1000:
            return f"{n:.4g} {unit}"
        n /= 1000
    return f"{n:.4g} TB"


def plot_data_volume(metrics: Mapping, path: str | Path) -> None:
    """Fig. 5: bytes per stage over the test set (log scale), from ``measure_volume``'s JSON only
    (:mod:`prinet.experiments.volume`); each bar carries its total and bytes per frame, the reductions are
    listed beside the bars, and the paper's printed totals (its full MMAUD test set) are marked, not compared."""
    stages = metrics["stages"]
    names = [s["name"] for s in stages]
    colors = {"counted": "C0", "arithmetic": "C1", "measured": "C2"}
    fig, (ax, side) = _pyplot().subplots(
        1, 2, figsize=(13, 5.5), dpi=120, gridspec_kw={"width_ratios": [3, 1.4]}
    )
    x = np.arange(len(stages))
    heights = [max(s["bytes_total"], 1) for s in stages]
    for how, color in colors.items():
        sel = [i for i, s in enumerate(stages) if s["how"] == how]
        if sel:
            ax.bar(x[sel], [heights[i] for i in sel], 0.7, color=color, label=f"ours: {how}")
    for i, s in enumerate(stages):
        ax.text(
            i,
            heights[i] * 1.3,
            f"{_si_bytes(s['bytes_total'])}\n{s['bytes_per_frame']:.6g} B/frame",
            ha="center",
            va="bottom",
            fontsize=6,
        )
    paper = metrics.get("paper", {})
    marks = [(names.index(n), v) for n, v in paper.get("bytes_total", {}).items() if n in names]
    if marks:
        ax.scatter(
            [i for i, _ in marks],
            [v for _, v in marks],
            marker="D",
            color="k",
            zorder=3,
            label=f"paper, its full MMAUD test set (k = {paper.get('k')})",
        )
        for i, v in marks:
            ax.annotate(
                _si_bytes(v), (i, v), xytext=(6, 0), textcoords="offset points", fontsize=6, va="center"
            )
    if "x_n" in names and "z" in names:  # the paper's headline reduction, above its two bars
        a, b = names.index("x_n"), names.index("z")
        red = next(r for r in metrics["reductions"] if r["from"] == ["x_n"] and r["to"] == ["z"])
        note = f"x^n -> z: -{100 * red['fraction']:.1f} %"
        if "x_n_to_z_fraction" in paper:
            note += f"\n(paper: -{100 * paper['x_n_to_z_fraction']:.1f} % at k = {paper['k']})"
        top = max([heights[a], heights[b]] + [v for i, v in marks if i in (a, b)])
        ax.text((a + b) / 2, top * 12, note, ha="center", va="bottom", fontsize=7, color="C3")
    ax.set_xticks(x, [s["label"] for s in stages], rotation=35, ha="right", fontsize=7)
    ax.set_yscale("log")
    ax.set_ylim(top=max(heights + [v for _, v in marks]) * 30)
    ax.set_ylabel(f"bytes over the test set ({metrics['frames']} frames, log scale)")
    ax.set_title(f"data volume per stage (k = {metrics['k']})")
    ax.legend(fontsize=7, loc="upper right")
    lines = [
        f"{' + '.join(r['from'])} -> {' + '.join(r['to'])}: "
        f"{100 * r['fraction']:.2f} % ({'x' + format(r['fold'], '.4g') if r['fold'] else '-'})"
        for r in metrics["reductions"]
    ]
    if "raw_to_z_fold" in paper:
        lines.append(f"paper: raw -> z x{paper['raw_to_z_fold']:.3g} (its test set)")
    side.axis("off")
    side.text(
        0, 1, "reduction (1 - to/from, fold)\n\n" + "\n".join(lines), va="top", fontsize=7, family="monospace"
    )
    save_figure(fig, path)


__all__ += ["plot_data_volume"]
