"""Figures and summaries are drawn from metrics.json alone: hand-made metrics of every experiment, no training."""

from __future__ import annotations

import json

import pytest

from prinet.experiments import experiment
from prinet.experiments.runner import write_outputs

PNG = b"\x89PNG\r\n\x1a\n"
K = [8, 16, 32, 64]


def s(mean, std=0.01):
    return {"mean": mean, "std": std, "values": [mean - std, mean + std]}


def row(v):
    return {"x": v, "y": v, "z": v, "mean": v}


def entry(v):
    return {"x": s(v), "y": s(v), "z": s(v), "mean": s(v)}


BASE = {"lidar_cluster": row(0.12), "box_fit": row(2.5), "train_mean": row(7.0), "count": 50}


def block(names, split_by="sequence"):
    return {
        "models": {n: entry(0.3 + 0.1 * i) for i, n in enumerate(names)},
        "baselines": BASE,
        "seeds": 2,
        "split_by": split_by,
    }


FUSION = ["Image Only", "Depth Only", "Simple Concat", "PRI-Net"]
METRICS = {
    "input": block(["ROI + box", "ROI only", "masked full image"]),
    "fusion": {**block(FUSION), "z_reduction_pct": s(20.0, 3.0), "paper": {"z_reduction_pct": 26.3}},
    "splat": {
        "k": K,
        "seeds": 1,
        "baselines": BASE,
        "methods": {m: {str(k): entry(0.2 + 0.01 * k) for k in K} for m in ("3DPCS (PRI-Net)", "PointNet")},
    },
    "ib-noise": {
        "k": K,
        "seeds": 1,
        "count": 50,
        "table": {
            lab: {"IB": {str(k): s(0.2) for k in K}, "MLP": {str(k): s(0.25) for k in K}}
            for lab in ("none", "mask_size=20, mask_ratio=0.1")
        },
        "paper": {
            lab: {"IB": {str(k): 0.16 for k in K}, "MLP": {str(k): 0.15 for k in K}}
            for lab in ("none", "mask_size=20, mask_ratio=0.1")
        },
        "branches": {
            lab: {"Image Only": s(2.0), "Depth Only": s(0.1)}
            for lab in ("none", "mask_size=20, mask_ratio=0.1")
        },
        "baselines": {
            lab: {"lidar_cluster": 0.12, "box_fit": 2.5, "train_mean": 7.0}
            for lab in ("none", "mask_size=20, mask_ratio=0.1")
        },
    },
    "rate": {
        "dtypes": ["f32", "f16", "i8"],
        "baselines": {"lidar_cluster": 0.12, "box_fit": 2.5, "train_mean": 7.0},
        "series": {
            "k sweep": [
                {
                    "k": k,
                    "beta": 1e-5,
                    "evaluate_rmse_mean_m": 0.3,
                    **{
                        d: {"bytes_per_frame": 40 + k * b, "rmse_m": row(0.3 + 0.01 * b)}
                        for d, b in (("f32", 4), ("f16", 2), ("i8", 1))
                    },
                }
                for k in K
            ]
        },
    },
    "split": {
        "seeds": 2,
        "splits": {by: block(["Image Only", "PRI-Net"], by) for by in ("sequence", "frame")},
        "frame_over_sequence": {n: entry(0.5) for n in ("Image Only", "PRI-Net")},
    },
}


def acc(v):
    return {d: s(v) for d in ("frame", "sequence", "online", "flights")}


def confusion(n):
    names = {"0": "mavic3", "1": "m30"}
    return {
        "count": 2 * n,
        "accuracy": 0.75,
        "per_class": {k: {"name": v} for k, v in names.items()},
        "confusion": [[n, 0], [n // 2, n - n // 2]],
        "no_class": [0, 0],
    }


METRICS["classify"] = {
    "seeds": 2,
    "sweep_seeds": 1,
    "count": 40,
    "flights": 4,
    "inputs": {"fused (PRI-Net)": acc(0.9), "image (Image Only)": acc(0.5), "depth (Depth Only)": acc(0.6)},
    "baselines": {"size": s(0.8), "majority": s(0.3)},
    "deployed": acc(0.93),
    "confusion": {"PRI-Net per frame": confusion(10), "size classifier": confusion(8)},
    "k": K,
    "by_k": {str(k): {"frame": s(0.85), "flights": s(0.95)} for k in K},
    "noise": {
        "none": {"frame": s(0.9), "flights": s(1.0)},
        "mask_size=20, mask_ratio=0.1": {"frame": s(0.8), "flights": s(0.9)},
    },
}
FIGURES = {
    "input": "fig2_input.png",
    "fusion": "fig3_fusion.png",
    "splat": "fig4_splat.png",
    "ib-noise": "table2_ib_noise.png",
    "rate": "rate.png",
    "split": "split.png",
    "classify": "classify.png",
}


@pytest.mark.parametrize("name", list(METRICS))
def test_figures_and_summary_from_metrics_json(name, tmp_path):
    mod = experiment(name)
    folder = tmp_path / name
    stored = write_outputs(folder, METRICS[name], mod.figures, mod.summary)
    assert stored == json.loads(json.dumps(METRICS[name]))
    png = (folder / FIGURES[name]).read_bytes()
    assert png[:8] == PNG and len(png) > 10_000
    summary = (folder / "summary.md").read_text()
    assert f"]({FIGURES[name]})" in summary
    if name == "classify":  # its baselines are the class ones
        assert "size classifier" in summary and "majority classifier" in summary
        assert "| what `predict` writes (PRI-Net: the size where measured, else its head) | 93.0" in summary
        assert (folder / "classify_confusion.png").read_bytes()[:8] == PNG
        return
    assert "lidar_cluster" in summary and ("train_mean" in summary or name == "rate")


def test_table2_bolds_the_better_of_each_pair_ours_and_the_papers():
    from prinet.experiments.ibnoise import table_markdown

    text = table_markdown(METRICS["ib-noise"])
    ib, mlp = [line for line in text.splitlines() if "| IB |" in line or "| MLP |" in line][:2]
    # ours: IB 0.2000 < MLP 0.2500 (bold IB); the paper's here: MLP 0.15 < IB 0.16 (bold MLP)
    assert "| **0.2000** | 0.1600 |" in ib and "| 0.2500 | **0.1500** |" in mlp


def test_data_volume_reads_the_xn_to_z_reduction_of_the_volume_module():
    from prinet.experiments.datavolume import xn_to_z_pct
    from prinet.experiments.report import HOLDS, volume_claims
    from prinet.experiments.volume import REDUCTIONS, fused_bytes, latent_bytes, reductions

    n = 29  # test frames
    names = {name for pair in REDUCTIONS for side in pair for name in side}
    totals = {name: 1e6 for name in names} | {"x_n": fused_bytes() * n, "z": latent_bytes(32) * n}
    metrics = {"reductions": reductions([{"name": k, "bytes_total": v} for k, v in totals.items()])}
    assert xn_to_z_pct(metrics) == 87.5  # 1 - 32 x 4 / (2 x 128 x 4), exactly
    (claim,) = volume_claims({"reduction_xn_to_z_pct": xn_to_z_pct(metrics)})
    assert claim.verdict == HOLDS and claim.ours == "87.5 %"
    metrics16 = {
        "reductions": reductions(
            [{"name": k, "bytes_total": v} for k, v in (totals | {"z": latent_bytes(64) * n}).items()]
        )
    }
    assert (
        volume_claims({"reduction_xn_to_z_pct": xn_to_z_pct(metrics16)})[0].verdict != HOLDS
    )  # 75 % at k=64


def test_table2_summary_puts_the_branches_beside_the_baselines():
    from prinet.experiments.ibnoise import summary

    text = summary(METRICS["ib-noise"])
    assert "| noise | Image Only | Depth Only | lidar_cluster | box_fit | train_mean |" in text
    assert "| none | 2.000 ± 0.010 | 0.100 ± 0.010 | 0.120 | 2.500 | 7.000 |" in text
    old = {**METRICS["ib-noise"]}
    del old["branches"]  # measured before the branches were: dashes, not an error
    assert "| none | - | - | 0.120 | 2.500 | 7.000 |" in summary(old)
