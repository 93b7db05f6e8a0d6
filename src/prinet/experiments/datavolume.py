"""Fig. 5 (paper section V-D): bytes per stage over the test set, from raw data to the latent on the wire.

The measurement is :func:`prinet.experiments.volume.measure_volume` and the figure
:func:`prinet.plots.plot_data_volume`, both written on another branch; this module only registers the
experiment and adapts the call. Until both are merged, running it is one clear error.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from prinet.experiments.runner import Context, Settings

NAME = "data-volume"
TITLE = "Fig. 5: data volume per stage"
FIGURE = "fig5_data_volume.png"
PAPER_XN_TO_Z_REDUCTION_PCT = 87.5


class NotInThisBuild(ValueError):
    """The experiment's module is not merged into this build."""


def _volume():
    try:
        return importlib.import_module("prinet.experiments.volume")
    except ModuleNotFoundError as exc:
        if exc.name != "prinet.experiments.volume":
            raise
        raise NotInThisBuild(
            "experiment data-volume: prinet.experiments.volume is not in this build (it is merged from the "
            "data-volume branch); run the other experiments, or a build that has it"
        ) from None


def needs(settings: Settings) -> list:
    """PRI-Net at the profile's k, seed 0 (the fusion experiment's run): its latent and message sizes."""
    from prinet.experiments.store import NO_NOISE, spec

    return [(spec("prinet", 0), NO_NOISE)]


def measure(ctx: Context) -> dict:
    volume = _volume()
    from prinet.experiments.store import spec

    run = ctx.store.train(spec("prinet", 0))
    # TODO(merge data-volume): match measure_volume's signature on the data-volume branch. Assumed here:
    # measure_volume(run_dir, cache_dir, data_dir_or_None) -> JSON-ready dict that holds the x^n -> z
    # reduction under "reduction_xn_to_z_pct" (report.py reads that key; rename it there if it differs).
    data = ctx.out / "work" / "data"
    metrics = volume.measure_volume(run, ctx.store.config.cache, data if data.is_dir() else None)
    return {"experiment": NAME, **metrics}


def figures(metrics: dict, folder: Path) -> list[Path]:
    from prinet import plots

    path = folder / FIGURE
    plots.plot_data_volume(
        metrics, path
    )  # TODO(merge data-volume): the branch's plot_data_volume(metrics, path)
    return [path]


def summary(metrics: dict) -> str:
    ours = metrics.get("reduction_xn_to_z_pct")
    return "\n".join(
        [
            f"# {TITLE}",
            "",
            f"x^n -> z reduction: {ours if ours is not None else '-'} % (paper: {PAPER_XN_TO_Z_REDUCTION_PCT} %)",
            "",
            f"![{TITLE}]({FIGURE})",
        ]
    )
