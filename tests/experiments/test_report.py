"""Verdicts are computed from numbers: each of the three outcomes on hand-made margins and metrics."""

from __future__ import annotations

import json

import pytest

from prinet.experiments.report import (
    FAILS,
    HOLDS,
    MISSING,
    WITHIN,
    claims,
    fusion_claims,
    verdict,
    write_report,
)


@pytest.mark.parametrize(
    ("margins", "expected"),
    [
        ((0.3, 0.2, 0.25), HOLDS),  # satisfied on every seed, mean 0.25 > std 0.05
        ((-0.3, -0.2, -0.25), FAILS),
        ((0.3, -0.2, 0.1), WITHIN),  # mean 0.067 < std 0.25
        ((0.1,), HOLDS),  # one seed: no spread, the sign decides
        ((-0.1,), FAILS),
        ((0.0,), HOLDS),  # exactly the paper's number (exact arithmetic) holds
        ((), MISSING),
    ],
)
def test_verdict_of_margins(margins, expected):
    assert verdict(margins) == expected


def _model(x, y, z):
    """A compare_models entry from per-seed values of each axis."""

    def s(values):
        m = sum(values) / len(values)
        sd = (sum((v - m) ** 2 for v in values) / (len(values) - 1)) ** 0.5 if len(values) > 1 else 0.0
        return {"mean": m, "std": sd, "values": list(values)}

    means = [(a + b + c) / 3 for a, b, c in zip(x, y, z)]
    return {"x": s(x), "y": s(y), "z": s(z), "mean": s(means)}


def _fusion(pri_z, io_z=(1.0, 1.0, 1.0)):
    red = [100 * (a - b) / a for a, b in zip(io_z, pri_z)]
    m = sum(red) / len(red)
    sd = (sum((v - m) ** 2 for v in red) / (len(red) - 1)) ** 0.5
    same = (0.5, 0.5, 0.5)
    return {
        "models": {
            "Image Only": _model((1, 1, 1), (1, 1, 1), io_z),
            "Depth Only": _model((2, 2, 2), (2, 2, 2), (2, 2, 2)),
            "Simple Concat": _model((1.2, 1.1, 1.3), (0.9, 0.8, 0.95), (3, 3, 3)),
            "PRI-Net": _model(same, same, pri_z),
        },
        "z_reduction_pct": {"mean": m, "std": sd, "values": red},
        "paper": {"z_reduction_pct": 26.3},
    }


def test_fusion_claims_reach_each_verdict():
    by_text = {c.text: c for c in fusion_claims(_fusion(pri_z=(0.5, 0.5, 0.5)))}
    assert by_text["PRI-Net has the lowest X RMSE of the four"].verdict == HOLDS
    assert by_text["Simple Concat is worse than Image Only on X"].verdict == HOLDS  # 1.2 / 1.1 / 1.3 vs 1
    assert by_text["Simple Concat is worse than Image Only on Y"].verdict == FAILS  # 0.8-0.95 vs 1
    z = "PRI-Net reduces the Z RMSE of Image Only by (at least) 26.3 %"
    assert by_text[z].verdict == HOLDS and by_text[z].margins == pytest.approx((23.7, 23.7, 23.7))
    # Z reductions of 20, 35 and 25 %: mean 26.67 %, std 7.6: within the seed spread of 26.3 %
    spread = {c.text: c for c in fusion_claims(_fusion(pri_z=(0.8, 0.65, 0.75)))}
    assert spread[z].verdict == WITHIN
    worse = {c.text: c for c in fusion_claims(_fusion(pri_z=(0.95, 0.9, 0.92)))}
    assert worse[z].verdict == FAILS


def test_report_from_metrics_files(tmp_path):
    (tmp_path / "fusion").mkdir()
    (tmp_path / "fusion" / "metrics.json").write_text(json.dumps(_fusion(pri_z=(0.5, 0.5, 0.5))))
    (tmp_path / "data-volume").mkdir()
    (tmp_path / "data-volume" / "metrics.json").write_text(json.dumps({"reduction_xn_to_z_pct": 87.5}))
    found = claims(tmp_path)
    verdicts = {c.source: set() for c in found}
    for c in found:
        verdicts[c.source].add(c.verdict)
    assert verdicts["Fig. 2"] == {MISSING} and verdicts["Table II"] == {MISSING}  # not run
    assert verdicts["Fig. 5"] == {HOLDS}  # 1 - 128 / 1024 exactly
    text = write_report(tmp_path).read_text()
    assert (
        "| Fig. 3 | PRI-Net reduces the Z RMSE of Image Only by (at least) 26.3 % | 26.3 % | 50.0 ± 0.0 %"
        in text
    )
    assert f"{HOLDS} " in text and MISSING in text


def test_classify_claims_are_computed_from_the_accuracies():
    from prinet.experiments.report import classify_claims

    def s(*values):
        mean = sum(values) / len(values)
        std = (sum((v - mean) ** 2 for v in values) / max(len(values) - 1, 1)) ** 0.5
        return {"mean": mean, "std": std, "values": list(values)}

    fused = {"frame": s(0.90, 0.92), "flights": s(0.95, 1.0)}
    m = {
        "inputs": {"fused (PRI-Net)": fused},
        "baselines": {"size": s(0.85, 0.80), "majority": s(0.95, 0.93)},
    }
    size, majority, flights = classify_claims(m)  # evaluations without the size classifier's flights
    assert size.verdict == HOLDS and size.margins == pytest.approx((0.05, 0.12))
    assert majority.verdict == FAILS  # 0.90 / 0.92 against 0.95 / 0.93
    assert flights.verdict == HOLDS and flights.margins == pytest.approx((0.05, 0.08))
    size, majority, size_flights, flights = classify_claims(m | {"size_flights": s(0.8, 0.875)})
    assert size_flights.text == "PRI-Net's flight decision beats the size classifier's"
    assert size_flights.verdict == HOLDS and size_flights.margins == pytest.approx((0.15, 0.125))
    assert classify_claims(None)[0].verdict == MISSING
    assert classify_claims({"skipped": "no class head"})[0].verdict == MISSING
