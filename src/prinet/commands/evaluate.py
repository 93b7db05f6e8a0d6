"""prinet evaluate: a run's best checkpoint on its held-out test sequences -> metrics JSON (and, for a run with a
class head, a confusion-matrix PNG beside it)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from prinet.commands.options import at_least, fraction, non_negative, positive

HELP = (
    "evaluate a run on its test sequences (per-axis/3D RMSE, error percentiles, range bins; class accuracy and "
    "the confusion matrix for a run with a class head), optionally noisy"
)
EXAMPLES = """
  prinet evaluate --run runs/prinet --cache cache/quick
  prinet evaluate --run runs/prinet --mask-size 20 --mask-ratio 0.1      # Table II interference
  prinet evaluate --run runs/prinet --split val --out val.json
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", required=True, help="run directory written by `prinet train`")
    p.add_argument("--cache", help="cache folder (default: the one the run was trained on)")
    p.add_argument(
        "--split", choices=["test", "val", "train"], default="test", help="part of the run's split"
    )
    p.add_argument(
        "--mask-size",
        type=at_least(0.0, float),
        default=0.0,
        help="occlusion square side in px at 224-px crops",
    )
    p.add_argument("--n-masks", type=positive, default=1, help="occlusion squares per crop (default 1)")
    p.add_argument(
        "--mask-ratio", type=fraction, default=0.0, help="probability of dropping each LiDAR point"
    )
    p.add_argument("--noise-seed", type=non_negative, default=0)
    p.add_argument(
        "--range-edges", help="range bin edges in metres, e.g. 0,10,20,40 (default 0,10,20,30,40,60,inf)"
    )
    p.add_argument(
        "--out",
        help="JSON path (default RUN/eval/<split>[_mask.._ratio..].json; the confusion PNG: <stem>_confusion.png)",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing JSON")
    p.add_argument("--batch-size", type=positive, default=64)
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-progress", action="store_true")


def parse_edges(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        return tuple(math.inf if t.strip() in ("inf", "Inf") else float(t) for t in text.split(","))
    except ValueError:
        raise ValueError(f"--range-edges: expected comma-separated numbers, found {text!r}") from None


def format_table(result) -> str:
    """The human-readable lines of an :class:`~prinet.train.records.EvalResult`."""
    from dataclasses import asdict

    m, b = result.metrics, result.baseline_train_mean
    lines = [
        f"{result.model} on {result.split} ({m['count']} samples, noise {asdict(result.noise)})",
        f"{'':>22s} {'x':>8s} {'y':>8s} {'z':>8s} {'mean':>8s} {'3D':>8s} {'median':>8s} {'p95':>8s}",
    ]
    for name, r in (("RMSE / error [m]", m), ("train-mean baseline", b)):
        axes = " ".join(f"{r['rmse_m'][a]:8.4f}" for a in "xyz")
        lines.append(
            f"{name:>22s} {axes} {r['rmse_mean_m']:8.4f} {r['rmse_3d_m']:8.4f} "
            f"{r['error_median_m']:8.4f} {r['error_p95_m']:8.4f}"
        )

    def part_line(label: str, r: dict) -> str:
        axes = " ".join(f"{r['rmse_m'][a]:8.4f}" for a in "xyz")
        return f"{label:>22s} {axes} {r['rmse_mean_m']:8.4f} {r['rmse_3d_m']:8.4f}"

    for name in ("with_points", "no_points"):
        part = getattr(result, name)
        if part and part.get("model"):
            lines.append(part_line(f"{name.replace('_', ' ')} [{part['count']}]", part["model"]))
    typed = result.typed_box
    if typed and typed.get("network_no_points"):
        lines.append(
            part_line(".. its network alone", typed["network_no_points"])
            + f"  (the {typed['answered']} views without a point are answered by their flight's box line)"
        )
    if result.uncertainty:
        cal = result.uncertainty["all"]
        lines.append(
            "within 1 / 2 sigma: "
            + ", ".join(f"{a} {cal['within_1sigma'][a]:.2f} / {cal['within_2sigma'][a]:.2f}" for a in "xyz")
        )
    for key, s in (result.folds_summary or {}).items():
        lines.append(f"{'folds ' + key:>22s} {s['mean']:.4f} ± {s['std']:.4f} (n={s['n']})")
    if result.classification:
        lines += class_lines(result.classification)
    return "\n".join(lines)


def class_lines(c: dict) -> list[str]:
    """The class part of :func:`format_table`: accuracies of the model and the baselines, the confusion matrix."""
    from prinet.train.classify import format_confusion

    def pct(m: dict) -> str:
        return "n/a" if m["accuracy"] is None else f"{100 * m['accuracy']:.1f} %"

    def size_flights(size: dict) -> str:  # evaluations written before the size baseline decided flights
        flights = size.get("sequences")
        return f", sequences {flights['correct']}/{flights['count']}" if flights else ""

    def decisions(name: str, m: dict) -> str:
        seq = m["sequences"]
        return (
            f"{name} [{m['frame']['count']} frames]: per frame {pct(m['frame'])}, per track "
            f"{pct(m['track_offline'])} (online {pct(m['track_online'])}), sequences "
            f"{seq['correct']}/{seq['count']} ({pct(seq)})"
        )

    size = c["baselines"]["size"]

    def alone(name: str, m: dict) -> str:  # a cue's own reading; its weight beside the size, where recorded
        weight = m.get("weight")
        return name if weight is None else f"{name} (its weight beside the size: {weight:.2f})"

    cues = {"crop": "the crops alone", "shade": "their shade alone"}
    crop = [decisions(alone(name, c[key]), c[key]) for key, name in cues.items() if c.get(key)]
    written = "what predict writes (size where measured, else the head" + (
        ", times the crops" + (" and their shade)" if c.get("shade") else ")") if crop else ")"
    )
    deployed = [decisions(written, c["deployed"])] if c.get("deployed") else []  # none in older evaluations
    return [
        decisions("class accuracy, class head", c),
        *crop,
        *deployed,
        f"class baselines: majority {pct(c['baselines']['majority'])}, size {pct(size)} "
        f"(no depth: {size['no_depth']}){size_flights(size)}",
        f"confusion per frame ({'what predict writes' if deployed else 'class head'}):",
        format_confusion(c["deployed"]["frame"] if deployed else c["frame"]),
    ]


def run(args: argparse.Namespace) -> int:
    from prinet.plots import plot_confusion
    from prinet.preprocess.dataset import NoiseConfig
    from prinet.train import evaluate_run
    from prinet.train.evaluate import eval_tag
    from prinet.train.metrics import DEFAULT_RANGE_EDGES_M
    from prinet.train.records import write_eval

    noise = NoiseConfig(args.mask_size, args.n_masks, args.mask_ratio, args.noise_seed)
    out = Path(args.out) if args.out else Path(args.run) / "eval" / f"{eval_tag(args.split, noise)}.json"
    if out.exists() and not args.force:
        raise ValueError(f"--out {out}: exists; pass --force to overwrite it")
    result = evaluate_run(
        args.run,
        args.cache,
        noise,
        args.split,
        parse_edges(args.range_edges) or DEFAULT_RANGE_EDGES_M,
        args.batch_size,
        args.device,
        progress=not args.no_progress,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    write_eval(out, result)
    c, png = result.classification, None
    if c:
        png = out.with_name(f"{out.stem}_confusion.png")
        panels = {
            "per frame": c["frame"],
            "per track": c["track_offline"],
            "size baseline": c["baselines"]["size"],
        }
        plot_confusion(panels, png, f"{result.model} on {result.split}: class confusion")
    print(format_table(result))
    summary = {"out": str(out), "rmse_mean_m": result.metrics["rmse_mean_m"]}
    if c:
        summary |= {"class_accuracy": c["frame"]["accuracy"], "confusion_png": str(png)}
    print(json.dumps(summary))
    return 0
