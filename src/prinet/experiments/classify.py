"""Drone classification (beyond the paper; MMAUD's second column): which input classifies, frame against flight.

Per test sample, the class head over what each run's edge sends (:meth:`~prinet.models.network.LocalizationModel.
classify`): PRI-Net's fused latent z, Image Only's image feature, Depth Only's depth feature; each per frame and
decided per flight (:mod:`prinet.track.classes`: offline over the whole flight, online causally), beside the two
non-learned baselines on the same samples (the majority class, the size classifier). Then PRI-Net over the latent
size k, under Table II's interference, and what the class term costs the position: PRI-Net trained with
``lambda_class`` 0 (no class head) against the default, seed by seed.
"""

from __future__ import annotations

from pathlib import Path

from prinet.experiments.ibnoise import NOISES
from prinet.experiments.runner import Context, Settings, fmt, pm, spread
from prinet.experiments.store import NO_NOISE
from prinet.experiments.store import spec as run_spec
from prinet.train.config import DEFAULT_TRAIN

NAME = "classify"
TITLE = "Drone classification: frame and flight, image, depth and fused inputs"
INPUTS = (
    ("fused (PRI-Net)", "prinet"),
    ("image (Image Only)", "image_only"),
    ("depth (Depth Only)", "depth_only"),
)
K = (8, 16, 32, 64)
#: Our names of the decisions -> their entries in an evaluation's ``classification`` (prinet.train.classify).
DECISIONS = {"frame": "frame", "sequence": "track_offline", "online": "track_online", "flights": "sequences"}
BASELINES = ("size", "majority")
#: The class term's weight of every run here (the default recipe's; the ``paper`` profile trains without one, so
#: there these are runs of their own); the position ablation trains with 0.
LAMBDA_CLASS = DEFAULT_TRAIN.lambda_class
FIGURE = "classify.png"
CONFUSION = "classify_confusion.png"


def spec(model: str, seed: int, latent_dim: int | None = None, lambda_class: float = LAMBDA_CLASS):
    """A run of this experiment: trained with the class term unless ``lambda_class`` says otherwise."""
    return run_spec(model, seed, latent_dim, lambda_class=lambda_class)


def needs(settings: Settings) -> list:
    seeds = range(settings.seeds)
    out = [(spec(m, s), NO_NOISE) for _, m in INPUTS for s in seeds]
    out += [(spec("prinet", s, lambda_class=0.0), NO_NOISE) for s in seeds]
    out += [(spec("prinet", s, k), NO_NOISE) for k in K for s in range(settings.sweep_seeds)]
    return out + [(spec("prinet", s), noise) for s in seeds for noise in NOISES.values()]


def accuracies(result) -> dict:
    """``{decision: accuracy}`` of one evaluation's class head and ``{baseline: accuracy}`` beside it."""
    c = result.classification
    if c is None:
        raise ValueError(f"{result.run}: its evaluation has no classification (a run without a class head)")
    model = {d: c[key]["accuracy"] for d, key in DECISIONS.items()}
    return {"model": model, "baselines": {b: c["baselines"][b]["accuracy"] for b in BASELINES}}


def measure(ctx: Context) -> dict:
    seeds, sweep = ctx.settings.seeds, ctx.settings.sweep_seeds
    inputs, confusion = {}, None
    for label, model in INPUTS:
        results = [ctx.evaluate(spec(model, s)) for s in range(seeds)]
        accs = [accuracies(r)["model"] for r in results]
        inputs[label] = {d: spread([a[d] for a in accs]) for d in DECISIONS}
        if model == "prinet":
            first = results[0]
            confusion = {
                "PRI-Net per frame": first.classification["frame"],
                "per flight (offline)": first.classification["track_offline"],
                "size classifier": first.classification["baselines"]["size"],
            }
            baselines = {b: spread([accuracies(r)["baselines"][b] for r in results]) for b in BASELINES}
            position = [r.metrics["rmse_mean_m"] for r in results]
    without = [ctx.evaluate(spec("prinet", s, lambda_class=0.0)).metrics["rmse_mean_m"] for s in range(seeds)]
    by_k = {
        str(k): {
            d: spread([accuracies(ctx.evaluate(spec("prinet", s, k)))["model"][d] for s in range(sweep)])
            for d in ("frame", "flights")
        }
        for k in K
    }
    noise = {
        label: {
            d: spread([accuracies(ctx.evaluate(spec("prinet", s), n))["model"][d] for s in range(seeds)])
            for d in ("frame", "flights")
        }
        for label, n in NOISES.items()
    }
    return {
        "experiment": NAME,
        "seeds": seeds,
        "sweep_seeds": sweep,
        "count": int(first.metrics["count"]),
        "flights": len(first.sequences),
        "inputs": inputs,
        "baselines": baselines,
        "confusion": confusion,
        "k": list(K),
        "by_k": by_k,
        "noise": noise,
        "position": {
            "with_class_term": spread(position),
            "without": spread(without),
            "change": spread([a - b for a, b in zip(position, without)]),
        },
    }


def figures(metrics: dict, folder: Path) -> list[Path]:
    from prinet.plots import plot_classify, plot_confusion

    path, confusion = folder / FIGURE, folder / CONFUSION
    plot_classify(metrics, path, f"{TITLE} ({metrics['seeds']} seed(s))")
    plot_confusion(metrics["confusion"], confusion, "classification, seed 0 (rows: true class)")
    return [path, confusion]


def summary(metrics: dict) -> str:
    pct = lambda e: pm({**e, "mean": 100 * e["mean"], "std": 100 * e["std"]}, 1)  # noqa: E731
    lines = [
        f"# {TITLE}",
        "",
        f"Test accuracy [%], {metrics['seeds']} seed(s), {metrics['count']} test samples of {metrics['flights']} "
        "flights. frame: each frame's own class; sequence: each frame given its flight's decision (offline, "
        "the mean of its frames' probabilities); online: the causal decision up to the frame; flights: the "
        "fraction of flights decided right.",
        "",
        "| input | frame | sequence | online | flights |",
        "|---|---|---|---|---|",
    ]
    for label, row in metrics["inputs"].items():
        lines.append(f"| {label} | {' | '.join(pct(row[d]) for d in DECISIONS)} |")
    for name, entry in metrics["baselines"].items():
        lines.append(f"| {name} classifier (non-learned) | {pct(entry)} | - | - | - |")
    lines += [
        "",
        "PRI-Net over the latent size k (frame / flights):",
        "",
        "| k | frame | flights |",
        "|---|---|---|",
    ]
    for k, row in metrics["by_k"].items():
        lines.append(f"| {k} | {pct(row['frame'])} | {pct(row['flights'])} |")
    lines += [
        "",
        "PRI-Net under Table II's interference:",
        "",
        "| noise | frame | flights |",
        "|---|---|---|",
    ]
    for label, row in metrics["noise"].items():
        lines.append(f"| {label} | {pct(row['frame'])} | {pct(row['flights'])} |")
    p = metrics["position"]
    lines += [
        "",
        f"Position, mean per-axis test RMSE [m]: with the class term {pm(p['with_class_term'])}, without "
        f"(`lambda_class` 0) {pm(p['without'])}; change per seed {', '.join(fmt(v) for v in p['change']['values'])}.",
        "",
        f"![{TITLE}]({FIGURE})",
        "",
        f"![confusion]({CONFUSION})",
    ]
    return "\n".join(lines)
