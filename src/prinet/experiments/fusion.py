"""Fig. 3 (paper section V-B): Image Only, Depth Only, Simple Concat and PRI-Net (RAF), per-axis test RMSE over
seeds, and PRI-Net's Z-axis RMSE reduction against Image Only (paper: 26.3 %)."""

from __future__ import annotations

from pathlib import Path

from prinet.experiments.runner import (
    Context,
    Settings,
    compare_models,
    comparison_needs,
    comparison_table,
    pm,
    spread,
)

NAME = "fusion"
TITLE = "Fig. 3: single modality against fusion"
MODELS = (
    ("Image Only", "image_only"),
    ("Depth Only", "depth_only"),
    ("Simple Concat", "simple_concat"),
    ("PRI-Net", "prinet"),
)
PAPER_Z_REDUCTION_PCT = 26.3
FIGURE = "fig3_fusion.png"


def needs(settings: Settings, split_by: str = "sequence") -> list:
    return comparison_needs(MODELS, settings.seeds, split_by)


def z_reduction(block: dict) -> dict:
    """PRI-Net's Z-axis RMSE reduction against Image Only, per seed (percent; positive: PRI-Net lower)."""
    io, pri = block["models"]["Image Only"]["z"]["values"], block["models"]["PRI-Net"]["z"]["values"]
    return spread([100.0 * (a - b) / a for a, b in zip(io, pri)])


def measure(ctx: Context, split_by: str = "sequence") -> dict:
    block = compare_models(ctx, MODELS, ctx.settings.seeds, split_by)
    return {
        "experiment": NAME,
        **block,
        "z_reduction_pct": z_reduction(block),
        "paper": {"z_reduction_pct": PAPER_Z_REDUCTION_PCT},
    }


def figures(metrics: dict, folder: Path) -> list[Path]:
    from prinet.plots import plot_model_bars

    path = folder / FIGURE
    red = metrics["z_reduction_pct"]
    paper = metrics["paper"]["z_reduction_pct"]
    note = f"PRI-Net Z RMSE vs Image Only: {-red['mean']:+.1f} % (paper {-paper:+.1f} %)"
    plot_model_bars(metrics, path, f"{TITLE} ({metrics['seeds']} seed(s))", note=note)
    return [path]


def summary(metrics: dict) -> str:
    red = metrics["z_reduction_pct"]
    lines = [
        f"# {TITLE}",
        "",
        f"Test RMSE over {metrics['seeds']} seed(s), mean ± std; "
        f"{metrics['baselines']['count']} test samples, split by {metrics['split_by']}.",
        "",
    ]
    lines += comparison_table(metrics)
    lines += [
        "",
        f"PRI-Net's Z-axis RMSE reduction against Image Only: {pm(red, 1)} % "
        f"(paper: {metrics['paper']['z_reduction_pct']} %).",
        "",
        f"![{TITLE}]({FIGURE})",
    ]
    return "\n".join(lines)
