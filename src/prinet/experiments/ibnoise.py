"""Table II (paper section V-D): the variational IB against the deterministic MLP bottleneck for k in
{8, 16, 32, 64}, clean and under the table's four interference settings (image occlusion squares of
``mask_size`` px at 224 px, LiDAR signal loss ``mask_ratio``), printed in the paper's layout with the better of
each pair in bold and the paper's numbers beside ours; beside them, under the same interference, the two
single-branch runs PRI-Net's branches come from (Image Only, Depth Only) and the geometric baselines."""

from __future__ import annotations

from pathlib import Path

from prinet.experiments.runner import Context, Settings, fmt, pm, spread
from prinet.experiments.store import spec
from prinet.preprocess.dataset import NoiseConfig
from prinet.storage import atomic_write

NAME = "ib-noise"
TITLE = "Table II: IB against the MLP bottleneck under interference"
K = (8, 16, 32, 64)
MODELS = (("IB", "prinet"), ("MLP", "prinet_mlp"))
BRANCHES = (("Image Only", "image_only"), ("Depth Only", "depth_only"))
#: The table's rows: label -> test-time interference.
NOISES = {
    "none": NoiseConfig(),
    "mask_size=20, mask_ratio=0.1": NoiseConfig(mask_size_px=20, mask_ratio=0.1),
    "mask_size=20, mask_ratio=0.2": NoiseConfig(mask_size_px=20, mask_ratio=0.2),
    "mask_size=40, mask_ratio=0.1": NoiseConfig(mask_size_px=40, mask_ratio=0.1),
    "mask_size=40, mask_ratio=0.2": NoiseConfig(mask_size_px=40, mask_ratio=0.2),
}
#: Table II of the paper (average test RMSE, metres), copied from pri-net.tex: noise -> model -> k.
PAPER = {
    "none": {"IB": (0.1589, 0.1542, 0.1580, 0.1595), "MLP": (0.1629, 0.1563, 0.1596, 0.1570)},
    "mask_size=20, mask_ratio=0.1": {
        "IB": (0.2041, 0.1820, 0.1966, 0.1908),
        "MLP": (0.2133, 0.1908, 0.2014, 0.1876),
    },
    "mask_size=20, mask_ratio=0.2": {
        "IB": (0.2033, 0.1867, 0.2022, 0.1923),
        "MLP": (0.2062, 0.1891, 0.2089, 0.1897),
    },
    "mask_size=40, mask_ratio=0.1": {
        "IB": (0.2190, 0.2084, 0.2094, 0.2113),
        "MLP": (0.2204, 0.2094, 0.2310, 0.2138),
    },
    "mask_size=40, mask_ratio=0.2": {
        "IB": (0.2179, 0.2010, 0.2169, 0.2081),
        "MLP": (0.2231, 0.2127, 0.2302, 0.2150),
    },
}
TABLE = "table2.md"
FIGURE = "table2_ib_noise.png"


def needs(settings: Settings) -> list:
    seeds, noises = range(settings.sweep_seeds), NOISES.values()
    fused = [(spec(m, s, k), noise) for _, m in MODELS for k in K for s in seeds for noise in noises]
    return fused + [(spec(m, s), noise) for _, m in BRANCHES for s in seeds for noise in noises]


def measure(ctx: Context) -> dict:
    seeds = ctx.settings.sweep_seeds
    table, branches, baselines = {}, {}, {}
    for label, noise in NOISES.items():
        branches[label] = {
            name: spread([ctx.evaluate(spec(model, s), noise).metrics["rmse_mean_m"] for s in range(seeds)])
            for name, model in BRANCHES
        }
        table[label] = {}
        for name, model in MODELS:
            table[label][name] = {}
            for k in K:
                results = [ctx.evaluate(spec(model, s, k), noise) for s in range(seeds)]
                table[label][name][str(k)] = spread([r.metrics["rmse_mean_m"] for r in results])
        first = results[0]
        baselines[label] = {n: e["metrics"]["rmse_mean_m"] for n, e in (first.baselines or {}).items()}
        baselines[label]["train_mean"] = first.baseline_train_mean["rmse_mean_m"]
    paper = {label: {m: dict(zip(map(str, K), v)) for m, v in rows.items()} for label, rows in PAPER.items()}
    return {
        "experiment": NAME,
        "k": list(K),
        "seeds": seeds,
        "table": table,
        "paper": paper,
        "branches": branches,
        "baselines": baselines,
        "count": int(first.metrics["count"]),
    }


def _cells(rows: dict, ks: list) -> dict:
    """``{model: [cell text]}`` with the lower of IB / MLP in bold per k."""
    out = {}
    for model in ("IB", "MLP"):
        other = "MLP" if model == "IB" else "IB"
        cells = []
        for k in ks:
            v, w = rows[model][str(k)], rows[other][str(k)]
            v, w = (v["mean"], w["mean"]) if isinstance(v, dict) else (v, w)
            cells.append(f"**{v:.4f}**" if v < w else f"{v:.4f}")
        out[model] = cells
    return out


def table_markdown(metrics: dict) -> str:
    """Table II in the paper's layout: per noise row IB and MLP over k, ours then the paper's, bold = better."""
    ks = metrics["k"]
    head = " | ".join(f"k={k} ours | k={k} paper" for k in ks)
    lines = [f"| noise | model | {head} |", "|---|---|" + "---|---|" * len(ks)]
    for label in metrics["table"]:
        ours, paper = _cells(metrics["table"][label], ks), _cells(metrics["paper"][label], ks)
        for model in ("IB", "MLP"):
            cells = " | ".join(f"{o} | {p}" for o, p in zip(ours[model], paper[model]))
            lines.append(f"| {label if model == 'IB' else ''} | {model} | {cells} |")
    return "\n".join(lines)


def figures(metrics: dict, folder: Path) -> list[Path]:
    from prinet.plots import plot_noise_table

    atomic_write(folder / TABLE, table_markdown(metrics) + "\n")
    path = folder / FIGURE
    plot_noise_table(metrics, path, f"{TITLE} ({metrics['seeds']} seed(s))")
    return [path]


def summary(metrics: dict) -> str:
    lines = [
        f"# {TITLE}",
        "",
        f"Average (mean per-axis) test RMSE [m], {metrics['seeds']} seed(s), "
        f"{metrics['count']} test samples; bold: the lower of IB / MLP (ours and the paper's separately).",
        "",
        table_markdown(metrics),
        "",
        "The single-branch runs and the baselines under the same interference (mean per-axis RMSE [m]):",
        "",
        "| noise | Image Only | Depth Only | lidar_cluster | box_fit | train_mean |",
        "|---|---|---|---|---|---|",
    ]
    for label, b in metrics["baselines"].items():
        branch = metrics.get("branches", {}).get(label, {})  # results measured before the branches were
        cells = [pm(branch[n]) if n in branch else "-" for n, _ in BRANCHES]
        cells += [fmt(b.get("lidar_cluster")), fmt(b.get("box_fit")), fmt(b["train_mean"])]
        lines.append(f"| {label} | {' | '.join(cells)} |")
    lines += ["", f"![{TITLE}]({FIGURE})"]
    return "\n".join(lines)
