"""Fig. 5 (paper section V-D): bytes per stage over the test set, from raw data to the latent on the wire.

The measurement is :func:`prinet.experiments.volume.measure_volume` and the figure
:func:`prinet.plots.plot_data_volume`; this module registers the experiment and adapts the call: the volume of
PRI-Net at the profile's k (seed 0, the fusion experiment's run) over its test frames, from the raw data the
cache was built from.
"""

from __future__ import annotations

from pathlib import Path

from prinet.experiments.runner import Context, Settings

NAME = "data-volume"
TITLE = "Fig. 5: data volume per stage"
FIGURE = "fig5_data_volume.png"
PAPER_XN_TO_Z_REDUCTION_PCT = 87.5


def needs(settings: Settings) -> list:
    """PRI-Net at the profile's k, seed 0 (the fusion experiment's run): its latent and message sizes."""
    from prinet.experiments.store import NO_NOISE, spec

    return [(spec("prinet", 0), NO_NOISE)]


def measure(ctx: Context) -> dict:
    from prinet.experiments.store import spec
    from prinet.experiments.volume import measure_volume

    run = ctx.store.train(spec("prinet", 0))
    # data_dir None: the cache manifest's source
    metrics = measure_volume(None, ctx.store.config.cache, run_dir=run)
    return {"experiment": NAME, **metrics, "reduction_xn_to_z_pct": xn_to_z_pct(metrics)}


def xn_to_z_pct(metrics: dict) -> float:
    """The x^n -> z reduction (percent) of :func:`~prinet.experiments.volume.measure_volume`'s ``reductions``."""
    for r in metrics["reductions"]:
        if r["from"] == ["x_n"] and r["to"] == ["z"]:
            return 100.0 * r["fraction"]
    raise ValueError("data-volume metrics: no x_n -> z reduction in 'reductions'")


def figures(metrics: dict, folder: Path) -> list[Path]:
    from prinet import plots

    path = folder / FIGURE
    plots.plot_data_volume(metrics, path)
    return [path]


def summary(metrics: dict) -> str:
    ours = metrics["reduction_xn_to_z_pct"]
    rows = ["| stage | bytes per frame | bytes over the test set | how |", "|---|---|---|---|"]
    rows += [
        f"| {s['label']} | {s['bytes_per_frame']:.1f} | {s['bytes_total']:.0f} | {s['how']} |"
        for s in metrics["stages"]
    ]
    return "\n".join(
        [
            f"# {TITLE}",
            "",
            f"{metrics['frames']} test frames, k = {metrics['k']}.",
            "",
            *rows,
            "",
            f"x^n -> z reduction: {ours:.1f} % (paper: {PAPER_XN_TO_Z_REDUCTION_PCT} %)",
            "",
            f"![{TITLE}]({FIGURE})",
        ]
    )
