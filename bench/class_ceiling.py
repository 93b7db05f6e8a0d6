"""The ceiling of a size cue for drone classification (:func:`prinet.train.size_class.size_ceiling`): the box's
physical size at the *true* depth, one Gaussian per class in log size, each frame and each flight (its frames'
mean) given the nearest class. No depth estimate, no network: what any classifier reading the size can reach
on these flights at best. Scored leaving one flight out at a time over every labelled flight of the cache, and
with ``--run`` on that run's val and test flights, fitted on its training flights. Writes
``bench/results/class_ceiling[-TAG].json`` and ``.png`` (or both under ``--out``); prints the tables.

Run: .venv/bin/python bench/class_ceiling.py --cache CACHE [--run RUN] [--out DIR] [--tag TAG]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import RESULTS, write_results  # noqa: E402
from prinet.plots import save_figure  # noqa: E402
from prinet.preprocess.cache import Cache  # noqa: E402
from prinet.train.classify import TYPES_BY_ID, format_confusion  # noqa: E402
from prinet.train.data import labelled_mask, part_indices  # noqa: E402
from prinet.train.records import read_run_record  # noqa: E402
from prinet.train.size_class import size_ceiling, true_size_m  # noqa: E402


def leave_one_flight_out(log_size, ids, groups, classes) -> dict:
    """Every flight decided by a ceiling fitted on all the others; the frames of each flight likewise."""
    frame_right = flight_right = 0
    for g in np.unique(groups):
        res = size_ceiling(log_size, ids, groups, groups != g, classes)
        frame_right += res["frame"]["correct"]
        flight_right += res["sequences"]["correct"]
    flights = len(np.unique(groups))
    return {
        "frames": len(ids),
        "frame_accuracy": frame_right / len(ids),
        "flights": flights,
        "flights_right": flight_right,
        "flight_accuracy": flight_right / flights,
    }


def plot(stats: dict, path: Path, title: str) -> None:
    """Per class: the mean log size with the frame spread and the flight spread as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [TYPES_BY_ID[int(c)].name for c in stats]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    means = [v["mean"] for v in stats.values()]
    ax.errorbar(x - 0.1, means, [v["frame_sd"] for v in stats.values()], fmt="o", capsize=3, label="frame sd")
    ax.errorbar(
        x + 0.1, means, [v["flight_sd"] for v in stats.values()], fmt="s", capsize=3, label="flight sd"
    )
    ax.set_xticks(x, names)
    ax.set_ylabel("log physical size at the true depth")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cache", required=True, help="a cache with class labels")
    p.add_argument(
        "--run", help="a run trained on the cache: also fit on its training flights, score the rest"
    )
    p.add_argument("--out", help="folder for the JSON and the PNG (default: bench/results/)")
    p.add_argument("--tag", default="", help="name of the results: class_ceiling-<tag>.json")
    args = p.parse_args(argv)
    cache = Cache(args.cache)
    ids_all = cache.column("class_id").astype(np.int64)
    every = np.flatnonzero(labelled_mask(cache) & (ids_all >= 0))
    if not len(every):
        raise SystemExit(f"bench/class_ceiling.py: {args.cache} holds no labelled sample with a class")
    classes = tuple(sorted(set(ids_all[every].tolist())))
    log_size, ids, groups = (
        np.log(true_size_m(cache, every)),
        ids_all[every],
        cache.sequences[every].astype(str),
    )

    payload: dict = {"cache": str(Path(args.cache).resolve()), "classes": list(classes)}
    payload["leave_one_flight_out"] = lofo = leave_one_flight_out(log_size, ids, groups, classes)
    payload["class_log_size"] = size_ceiling(log_size, ids, groups, np.ones(len(ids), bool), classes)[
        "class_log_size"
    ]
    print(
        f"size at the true depth, leave one flight out over {lofo['flights']} flights ({lofo['frames']} frames):"
    )
    print(
        f"  per frame {100 * lofo['frame_accuracy']:.1f} %, flights {lofo['flights_right']} of {lofo['flights']}"
    )
    if args.run:
        split = read_run_record(Path(args.run)).split
        fit_rows = np.isin(every, part_indices(cache, split, "train"))
        for part in ("val", "test"):
            score = np.isin(every, part_indices(cache, split, part))
            keep = fit_rows | score
            res = size_ceiling(log_size[keep], ids[keep], groups[keep], fit_rows[keep], classes)
            payload[part] = res
            print(
                f"{args.run} {part}: per frame {100 * res['frame']['accuracy']:.1f} % of {res['frame']['count']}, "
                f"flights {res['sequences']['correct']} of {res['sequences']['count']}"
            )
            print(format_confusion(res["sequences"]))
    print(
        "every flight, per class: mean log size, frame sd, flight sd (what a flight's mean cannot average away)"
    )
    for c, v in payload["class_log_size"].items():
        print(f"  {TYPES_BY_ID[int(c)].name:10s} {v['mean']:+.3f}  {v['frame_sd']:.3f}  {v['flight_sd']:.3f}")

    name = f"class_ceiling-{args.tag}" if args.tag else "class_ceiling"
    out = Path(args.out) if args.out else RESULTS
    write_results(name, payload, out)
    plot(payload["class_log_size"], out / f"{name}.png", "physical size at the true depth, per class")
    return 0


if __name__ == "__main__":
    sys.exit(main())
