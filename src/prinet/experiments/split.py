"""Beyond the paper: the fusion comparison with the 8:2 split made by sequence (whole flights held out, the
default) and by frame (random frames held out, so each test frame has near-duplicate neighbours in training).

The paper's "8:2 split" does not say which it did. The ratio frame / sequence of each model's test RMSE shows
how much a frame split flatters it (below 1: the frame split reports a lower error than the model has on
flights it never saw). The sequence half is the ``fusion`` experiment's runs, shared; the frame half trains
every model again (``split_seeds``, 3 in the quick profile; docs/experiments.md has the budget).
"""

from __future__ import annotations

from pathlib import Path

from prinet.experiments import fusion
from prinet.experiments.runner import (
    AXES,
    Context,
    Settings,
    compare_models,
    comparison_needs,
    comparison_table,
    fmt,
    spread,
)

NAME = "split"
TITLE = "Sequence split against frame split"
SPLITS = ("sequence", "frame")
MODELS = fusion.MODELS
FIGURE = "split.png"


def needs(settings: Settings) -> list:
    return [n for by in SPLITS for n in comparison_needs(MODELS, settings.split_seeds, by)]


def flattery(blocks: dict) -> dict:
    """Per model and axis: frame-split RMSE over sequence-split RMSE, per seed (same seed, both splits)."""
    out = {}
    for name in blocks["sequence"]["models"]:
        seq, frame = blocks["sequence"]["models"][name], blocks["frame"]["models"][name]
        out[name] = {
            a: spread([f / s for s, f in zip(seq[a]["values"], frame[a]["values"])]) for a in (*AXES, "mean")
        }
    return out


def measure(ctx: Context) -> dict:
    seeds = ctx.settings.split_seeds
    blocks = {by: compare_models(ctx, MODELS, seeds, by) for by in SPLITS}
    return {
        "experiment": NAME,
        "seeds": seeds,
        "splits": blocks,
        "frame_over_sequence": flattery(blocks),
    }


def figures(metrics: dict, folder: Path) -> list[Path]:
    from prinet.plots import plot_split

    path = folder / FIGURE
    plot_split(metrics, path, f"{TITLE}: mean per-axis test RMSE ({metrics['seeds']} seed(s))")
    return [path]


def summary(metrics: dict) -> str:
    lines = [f"# {TITLE}", ""]
    for by in SPLITS:
        block = metrics["splits"][by]
        lines += [f"## split by {by} ({block['baselines']['count']} test samples)", ""]
        lines += comparison_table(block) + [""]
    lines += [
        "## how much a frame split flatters each model",
        "",
        "| model | frame / sequence RMSE, mean axis | Z |",
        "|---|---|---|",
    ]
    for name, ratio in metrics["frame_over_sequence"].items():
        lines.append(f"| {name} | {fmt(ratio['mean']['mean'], 2)} | {fmt(ratio['z']['mean'], 2)} |")
    lines += [
        "",
        "Below 1: the frame split reports a lower error than the model makes on unseen flights.",
        "",
        f"![{TITLE}]({FIGURE})",
    ]
    return "\n".join(lines)
