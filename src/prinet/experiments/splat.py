"""Fig. 4 (paper section V-C): the 3DPCS depth pipeline (PRI-Net) against the point-cloud baseline (PointNet on
the ROI-frustum points) for latent widths k in {8, 16, 32, 64}: test RMSE against k."""

from __future__ import annotations

from pathlib import Path

from prinet.experiments.runner import Context, Settings, baseline_rows, baseline_table, model_entry, pm
from prinet.experiments.store import spec
from prinet.preprocess.dataset import NoiseConfig

NAME = "splat"
TITLE = "Fig. 4: 3DPCS against the point-cloud baseline over k"
K = (8, 16, 32, 64)
METHODS = (("3DPCS (PRI-Net)", "prinet"), ("PointNet", "prinet_pointnet"))
FIGURE = "fig4_splat.png"


def needs(settings: Settings) -> list:
    return [
        (spec(m, s, k), NoiseConfig()) for _, m in METHODS for k in K for s in range(settings.sweep_seeds)
    ]


def measure(ctx: Context) -> dict:
    seeds = ctx.settings.sweep_seeds
    methods, first = {}, None
    for name, model in METHODS:
        methods[name] = {}
        for k in K:
            results = [ctx.evaluate(spec(model, s, k)) for s in range(seeds)]
            methods[name][str(k)] = model_entry(results)
            first = first or results[0]
    return {
        "experiment": NAME,
        "k": list(K),
        "seeds": seeds,
        "methods": methods,
        "baselines": baseline_rows(first),
    }


def figures(metrics: dict, folder: Path) -> list[Path]:
    from prinet.plots import plot_k_sweep

    path = folder / FIGURE
    plot_k_sweep(metrics, path, f"{TITLE} ({metrics['seeds']} seed(s))")
    return [path]


def summary(metrics: dict) -> str:
    ks = metrics["k"]
    lines = [
        f"# {TITLE}",
        "",
        f"Mean per-axis test RMSE [m] over {metrics['seeds']} seed(s).",
        "",
        "| method | " + " | ".join(f"k={k}" for k in ks) + " |",
        "|---|" + "---|" * len(ks),
    ]
    for name, per_k in metrics["methods"].items():
        lines.append(f"| {name} | " + " | ".join(pm(per_k[str(k)]["mean"]) for k in ks) + " |")
    lines += [
        "",
        "Baselines (no k):",
        "",
        "| estimator | X [m] | Y [m] | Z [m] | mean [m] |",
        "|---|---|---|---|---|",
    ]
    lines += baseline_table(metrics["baselines"])
    lines += [
        "",
        "Paper: 3DPCS lower at every k and more stable across k (no numbers given).",
        "",
        f"![{TITLE}]({FIGURE})",
    ]
    return "\n".join(lines)
