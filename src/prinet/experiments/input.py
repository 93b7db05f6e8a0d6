"""Fig. 2 (paper section V-B): Image Only with its three input strategies, per-axis test RMSE over seeds.

The paper's figure carries no numbers in the text; its claim is the order: ROI crops with the box vector best,
ROI crops alone slightly worse, the masked full image worst (checked in ``report.md``).
"""

from __future__ import annotations

from pathlib import Path

from prinet.experiments.runner import Context, Settings, compare_models, comparison_needs, comparison_table

NAME = "input"
TITLE = "Fig. 2: Image Only input strategies"
MODELS = (
    ("ROI + box", "image_only"),
    ("ROI only", "image_only_roi"),
    ("masked full image", "image_only_masked_full"),
)
FIGURE = "fig2_input.png"


def needs(settings: Settings) -> list:
    return comparison_needs(MODELS, settings.seeds)


def measure(ctx: Context) -> dict:
    return {"experiment": NAME, **compare_models(ctx, MODELS, ctx.settings.seeds)}


def figures(metrics: dict, folder: Path) -> list[Path]:
    from prinet.plots import plot_model_bars

    path = folder / FIGURE
    plot_model_bars(metrics, path, f"{TITLE} ({metrics['seeds']} seed(s))")
    return [path]


def summary(metrics: dict) -> str:
    lines = [
        f"# {TITLE}",
        "",
        f"Test RMSE over {metrics['seeds']} seed(s), mean ± std; "
        f"{metrics['baselines']['count']} test samples.",
        "",
    ]
    lines += comparison_table(metrics)
    lines += [
        "",
        "Paper: ROI + box best, ROI only slightly worse, masked full image worst (no numbers given).",
        "",
        f"![{TITLE}]({FIGURE})",
    ]
    return "\n".join(lines)
