"""Drone classification (beyond the paper; MMAUD's second column): which input classifies, frame against flight.

Per test sample, the class head over what each run's edge sends (:meth:`~prinet.models.network.LocalizationModel.
classify`): PRI-Net's class cue (box size and depth, carried in its z), Image Only's image feature, Depth Only's
depth feature; each per frame and decided per flight (:mod:`prinet.track.classes`: offline over the whole flight,
online causally), beside the two non-learned baselines on the same samples (the majority class, the size
classifier); then PRI-Net over the latent size k and under Table II's interference. The class head is fitted
after the position training (:mod:`prinet.train.class_head`), so the runs are those of the other experiments and
their positions are those of runs without it (tested bit for bit).
"""

from __future__ import annotations

from pathlib import Path

from prinet.experiments.ibnoise import NOISES
from prinet.experiments.runner import Context, Settings, pm, spread
from prinet.experiments.store import NO_NOISE, spec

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
FIGURE = "classify.png"
CONFUSION = "classify_confusion.png"


def skipped(settings: Settings) -> str | None:
    """Why this experiment cannot run under ``settings`` (a profile without class heads), else ``None``."""
    if settings.train_config().class_steps == 0:
        return f"the {settings.profile} profile trains no class head (TrainConfig.class_steps 0: Table I has none)"
    return None


def needs(settings: Settings) -> list:
    if skipped(settings):
        return []
    seeds = range(settings.seeds)
    out = [(spec(m, s), NO_NOISE) for _, m in INPUTS for s in seeds]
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
    why = skipped(ctx.settings)
    if why:
        return {"experiment": NAME, "skipped": why}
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
            # evaluations stored before the size classifier decided flights have none
            flights = [r.classification["baselines"]["size"].get("sequences") for r in results]
            size_flights = spread([f["accuracy"] for f in flights]) if all(flights) else None
            # what predict writes (the size where measured, the head elsewhere); none in older evaluations
            written = [r.classification.get("deployed") for r in results]
            deployed = None
            if all(written):
                deployed = {d: spread([w[key]["accuracy"] for w in written]) for d, key in DECISIONS.items()}
                confusion["what predict writes"] = first.classification["deployed"]["frame"]
            cues = {}  # each cue of the runs' crop classifiers alone, where every run has it
            for cue in ("crop", "shade"):
                found = [r.classification.get(cue) for r in results]
                if all(found):
                    cues[cue] = {
                        d: spread([c[key]["accuracy"] for c in found]) for d, key in DECISIONS.items()
                    }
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
        "size_flights": size_flights,
        "deployed": deployed,
        **cues,
        "confusion": confusion,
        "k": list(K),
        "by_k": by_k,
        "noise": noise,
    }


def figures(metrics: dict, folder: Path) -> list[Path]:
    from prinet.plots import plot_classify, plot_confusion

    if "skipped" in metrics:
        return []
    path, confusion = folder / FIGURE, folder / CONFUSION
    plot_classify(metrics, path, f"{TITLE} ({metrics['seeds']} seed(s))")
    plot_confusion(metrics["confusion"], confusion, "classification, seed 0 (rows: true class)")
    return [path, confusion]


def summary(metrics: dict) -> str:
    if "skipped" in metrics:
        return f"# {TITLE}\n\nNot run: {metrics['skipped']}."
    pct = lambda e: pm({**e, "mean": 100 * e["mean"], "std": 100 * e["std"]}, 1)  # noqa: E731
    lines = [
        f"# {TITLE}",
        "",
        f"Test accuracy [%], {metrics['seeds']} seed(s), {metrics['count']} test samples of {metrics['flights']} "
        "flights. frame: each frame's own class; sequence: each frame given its flight's decision (offline, "
        "the mean of its frames' probabilities); online: the causal decision up to the frame; flights: the "
        "fraction of flights decided right (the size classifier's: the class of a flight's mean size).",
        "",
        "| input | frame | sequence | online | flights |",
        "|---|---|---|---|---|",
    ]
    for label, row in metrics["inputs"].items():
        lines.append(f"| {label} | {' | '.join(pct(row[d]) for d in DECISIONS)} |")
    for cue, label in (
        ("crop", "the crops alone (crop classifier, at weight 1)"),
        ("shade", "their shade alone (at weight 1)"),
    ):
        if metrics.get(cue):
            lines.append(f"| {label} | {' | '.join(pct(metrics[cue][d]) for d in DECISIONS)} |")
    if metrics.get("deployed"):
        row = metrics["deployed"]
        crops = ", times the crop classifier" if metrics.get("crop") else ""
        crops += " and the shade" if metrics.get("shade") else ""
        lines.append(
            f"| what `predict` writes (PRI-Net: the size where measured, else its head{crops}) | "
            f"{' | '.join(pct(row[d]) for d in DECISIONS)} |"
        )
    size_flights = metrics.get("size_flights")
    for name, entry in metrics["baselines"].items():
        flights = pct(size_flights) if name == "size" and size_flights else "-"
        lines.append(f"| {name} classifier (non-learned) | {pct(entry)} | - | - | {flights} |")
    for title, column, rows in (
        ("PRI-Net over the latent size k:", "k", metrics["by_k"]),
        ("PRI-Net under Table II's interference:", "noise", metrics["noise"]),
    ):
        lines += ["", title, "", f"| {column} | frame | flights |", "|---|---|---|"]
        lines += [f"| {key} | {pct(row['frame'])} | {pct(row['flights'])} |" for key, row in rows.items()]
    lines += [
        "",
        f"![{TITLE}]({FIGURE})",
        "",
        f"![confusion]({CONFUSION})",
    ]
    return "\n".join(lines)
