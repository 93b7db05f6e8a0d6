"""``report.md``: every claim of the paper's section V beside our number and a verdict computed from them.

A claim is an inequality the paper states (``PRI-Net's Z RMSE is below Image Only's``; ``IB beats MLP at
k = 8 with no noise``; ``the Z reduction is 26.3 %``, read as at least that much). Its *margin* per seed is
how far our numbers satisfy it (positive: satisfied), paired by seed; :func:`verdict` turns the margins into
``holds`` / ``does not hold`` / ``within the seed spread`` (the mean margin is no larger than the margins'
standard deviation over seeds). With one seed there is no spread and the sign alone decides. Nothing here is
written by hand or chosen after seeing the numbers; an experiment whose ``metrics.json`` is missing makes
its claims ``not measured``.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from prinet.experiments.runner import AXES, fmt, pm
from prinet.storage import atomic_write, read_json

HOLDS, FAILS, WITHIN, MISSING = "holds", "does not hold", "within the seed spread", "not measured"


def verdict(margins: Sequence[float]) -> str:
    """The verdict of per-seed margins (positive: the claim is satisfied on that seed)."""
    if not margins:
        return MISSING
    mean = statistics.fmean(margins)
    if len(margins) > 1 and abs(mean) <= statistics.stdev(margins):
        return WITHIN
    return HOLDS if mean >= 0 else FAILS


@dataclass(frozen=True)
class Claim:
    """One claim: where the paper makes it, what it says, the paper's figure, ours, the margins and verdict."""

    source: str
    text: str
    paper: str
    ours: str
    margins: tuple[float, ...]

    @property
    def verdict(self) -> str:
        return verdict(self.margins)


def _diff(a: Sequence[float], b: Sequence[float]) -> tuple[float, ...]:
    """Per seed ``a - b``."""
    return tuple(x - y for x, y in zip(a, b))


def _vals(entry: dict) -> list[float]:
    return entry["values"]


def input_claims(m: dict | None) -> list[Claim]:
    src = "Fig. 2"
    if m is None:
        return [Claim(src, "input strategies", "", "", ())]
    rb, r, full = (m["models"][n]["mean"] for n in ("ROI + box", "ROI only", "masked full image"))
    return [
        Claim(
            src,
            "ROI + box has a lower mean RMSE than ROI only",
            "best",
            f"{fmt(rb['mean'])} vs {fmt(r['mean'])} m",
            _diff(_vals(r), _vals(rb)),
        ),
        Claim(
            src,
            "ROI only has a lower mean RMSE than the masked full image",
            "worst: full",
            f"{fmt(r['mean'])} vs {fmt(full['mean'])} m",
            _diff(_vals(full), _vals(r)),
        ),
    ]


def fusion_claims(m: dict | None) -> list[Claim]:
    src = "Fig. 3"
    if m is None:
        return [Claim(src, "fusion comparison and the 26.3 % Z reduction", "", "", ())]
    models = m["models"]
    others = [n for n in models if n != "PRI-Net"]
    out = []
    for a in AXES:
        pri = _vals(models["PRI-Net"][a])
        best_other = [min(models[n][a]["values"][i] for n in others) for i in range(len(pri))]
        out.append(
            Claim(
                src,
                f"PRI-Net has the lowest {a.upper()} RMSE of the four",
                "lowest",
                f"{fmt(models['PRI-Net'][a]['mean'])} vs best other {fmt(statistics.fmean(best_other))} m",
                _diff(best_other, pri),
            )
        )
    for a in AXES:
        sc, io = models["Simple Concat"][a], models["Image Only"][a]
        out.append(
            Claim(
                src,
                f"Simple Concat is worse than Image Only on {a.upper()}",
                "worse",
                f"{fmt(sc['mean'])} vs {fmt(io['mean'])} m",
                _diff(_vals(sc), _vals(io)),
            )
        )
    red, paper = m["z_reduction_pct"], m["paper"]["z_reduction_pct"]
    out.append(
        Claim(
            src,
            "PRI-Net reduces the Z RMSE of Image Only by (at least) 26.3 %",
            f"{paper} %",
            f"{pm(red, 1)} %",
            tuple(v - paper for v in red["values"]),
        )
    )
    return out


def splat_claims(m: dict | None) -> list[Claim]:
    src = "Fig. 4"
    if m is None:
        return [Claim(src, "3DPCS against PointNet over k", "", "", ())]
    pcs, pn = m["methods"]["3DPCS (PRI-Net)"], m["methods"]["PointNet"]
    out = [
        Claim(
            src,
            f"3DPCS has a lower mean RMSE than PointNet at k={k}",
            "lower",
            f"{fmt(pcs[str(k)]['mean']['mean'])} vs {fmt(pn[str(k)]['mean']['mean'])} m",
            _diff(_vals(pn[str(k)]["mean"]), _vals(pcs[str(k)]["mean"])),
        )
        for k in m["k"]
    ]
    seeds = len(pcs[str(m["k"][0])]["mean"]["values"])

    def ranges(method):
        return [
            max(method[str(k)]["mean"]["values"][i] for k in m["k"])
            - min(method[str(k)]["mean"]["values"][i] for k in m["k"])
            for i in range(seeds)
        ]

    r_pcs, r_pn = ranges(pcs), ranges(pn)
    out.append(
        Claim(
            src,
            "3DPCS is more stable across k (smaller range of the mean RMSE over k)",
            "more stable",
            f"range {fmt(statistics.fmean(r_pcs))} vs {fmt(statistics.fmean(r_pn))} m",
            _diff(r_pn, r_pcs),
        )
    )
    return out


def table2_claims(m: dict | None) -> list[Claim]:
    src = "Table II"
    if m is None:
        return [Claim(src, "IB against MLP under interference", "", "", ())]
    out = []
    for label, rows in m["paper"].items():
        for k in m["k"]:
            k = str(k)
            p_ib, p_mlp = rows["IB"][k], rows["MLP"][k]
            better, worse = ("IB", "MLP") if p_ib < p_mlp else ("MLP", "IB")
            ours = m["table"][label]
            out.append(
                Claim(
                    src,
                    f"{better} beats {worse} at k={k}, noise {label}",
                    f"{p_ib:.4f} / {p_mlp:.4f}",
                    f"{ours['IB'][k]['mean']:.4f} / {ours['MLP'][k]['mean']:.4f}",
                    _diff(_vals(ours[worse][k]), _vals(ours[better][k])),
                )
            )
    return out


def volume_claims(m: dict | None) -> list[Claim]:
    src = "Fig. 5"
    text = "z (k=32) is 87.5 % smaller than x^n"
    ours = None if m is None else m.get("reduction_xn_to_z_pct")  # written by datavolume.measure
    if ours is None:
        return [Claim(src, text, "87.5 %", "-", ())]
    # exact arithmetic, no seeds: compared at the paper's precision (one decimal)
    return [Claim(src, text, "87.5 %", f"{ours:.1f} %", (round(ours, 1) - 87.5,))]


def load(out: Path, name: str) -> dict | None:
    path = out / name / "metrics.json"
    return read_json(path) if path.is_file() else None


def classify_claims(m: dict | None) -> list[Claim]:
    """Beyond the paper (MMAUD's class column): what the class head must show to earn its place."""
    src = "classify"
    if m is None or "skipped" in m:
        return [Claim(src, "drone classification", "", "", ())]
    fused = m["inputs"]["fused (PRI-Net)"]
    frame, flights = fused["frame"], fused["flights"]
    out = [
        Claim(
            src,
            f"PRI-Net's per-frame class accuracy beats the {name} classifier",
            "-",
            f"{pm(frame)} vs {pm(entry)}",
            _diff(_vals(frame), _vals(entry)),
        )
        for name, entry in m["baselines"].items()
    ]
    if m.get("size_flights"):
        out.append(
            Claim(
                src,
                "PRI-Net's flight decision beats the size classifier's",
                "-",
                f"{pm(flights)} vs {pm(m['size_flights'])}",
                _diff(_vals(flights), _vals(m["size_flights"])),
            )
        )
    out.append(
        Claim(
            src,
            "Deciding per flight is at least as accurate as per frame",
            "-",
            f"flights {pm(flights)} vs frames {pm(frame)}",
            _diff(_vals(flights), _vals(frame)),
        )
    )
    return out


def claims(out: Path) -> list[Claim]:
    """Every claim, from the experiments' ``metrics.json`` files under ``out``."""
    return [
        *input_claims(load(out, "input")),
        *fusion_claims(load(out, "fusion")),
        *splat_claims(load(out, "splat")),
        *table2_claims(load(out, "ib-noise")),
        *volume_claims(load(out, "data-volume")),
        *classify_claims(load(out, "classify")),
    ]


def write_report(out: Path) -> Path:
    """Write ``out/report.md`` from the experiments' metrics under ``out``."""
    found = claims(out)
    counts = {v: sum(c.verdict == v for c in found) for v in (HOLDS, FAILS, WITHIN, MISSING)}
    lines = [
        "# prinet: the paper's claims against our runs",
        "",
        "Every verdict is computed from the numbers (`prinet.experiments.report.verdict`): per seed, the margin by "
        "which our numbers satisfy the claim; *within the seed spread* when the mean margin is no larger than "
        "its standard deviation over seeds, else *holds* or *does not hold* by its sign (one seed: the sign).",
        "",
        ", ".join(f"{n} {v}" for v, n in counts.items()),
        "",
        "| source | claim | paper | ours | margin (mean) | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for c in found:
        margin = fmt(statistics.fmean(c.margins), 4) if c.margins else "-"
        lines.append(f"| {c.source} | {c.text} | {c.paper} | {c.ours} | {margin} | {c.verdict} |")
    lines += ["", "Per experiment (tables, figures, baselines):", ""]
    for name in ("input", "fusion", "splat", "ib-noise", "data-volume", "rate", "split", "classify"):
        if (out / name / "summary.md").is_file():
            lines.append(f"- [{name}]({name}/summary.md)")
    split = load(out, "split")
    if split is not None:
        ratios = ", ".join(
            f"{n} {fmt(r['mean']['mean'], 2)}" for n, r in split["frame_over_sequence"].items()
        )
        lines += [
            "",
            f"Beyond the paper, a frame split against a sequence split (test RMSE ratio, < 1 flatters): "
            f"{ratios}.",
        ]
    path = out / "report.md"
    atomic_write(path, "\n".join(lines) + "\n")
    return path
