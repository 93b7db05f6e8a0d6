"""prinet score: a results CSV against every label, as the challenge scores it (JSON, a PNG per flight, and the
class confusion matrix where the results carry a Classification)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = (
    "score a results CSV against every label: coverage, RMSE over all labels, by gap and range, class accuracy "
    "and confusion (JSON + PNG)"
)
EXAMPLES = """
  prinet score --results test.csv --data data/quick                     # labels of the folder's sequences
  prinet score --results test.csv --data data/quick --run runs/prinet --split test   # the run's test flights
  prinet score --results mmaud_results.csv --labels val_labels.csv      # a withheld-label split
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--results", required=True, help="results CSV (Sequence, Timestamp, Position, ...)")
    truth = p.add_mutually_exclusive_group(required=True)
    truth.add_argument("--data", help="dataset folder whose ground_truth/ holds the labels")
    truth.add_argument("--labels", help="labels CSV in the results format (a withheld-label split)")
    p.add_argument("--run", help="with --split: score only that part of the run's split")
    p.add_argument("--split", choices=["all", "train", "val", "test"], default="all")
    p.add_argument("--detail", help="the results' side file (default RESULTS.detail.csv when present)")
    p.add_argument("--out", help="score JSON (default RESULTS.score.json)")
    p.add_argument(
        "--plots",
        help="folder for one PNG per flight (default RESULTS.plots/); 'none': no figure (nor the class confusion "
        "matrix, <out stem>_confusion.png)",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")


def _labels(args: argparse.Namespace) -> dict:
    from prinet.data.results import read_results_csv
    from prinet.score import labels_of_dataset, labels_of_rows

    if args.labels:
        return labels_of_rows(read_results_csv(args.labels), f"--labels {args.labels}")
    from prinet.data.mmaud import open_dataset

    ds = open_dataset(args.data)
    names = None
    if args.split != "all":
        if not args.run:
            raise ValueError("--split: needs --run (whose stored split names the sequences)")
        from prinet.train.records import read_run_record

        names = {key.rsplit("/", 1)[-1] for key in read_run_record(args.run).split.sequences(args.split)}
    labels = labels_of_dataset(ds, names)
    if not labels:
        raise ValueError(f"--data {args.data}: no sequence with ground_truth/ labels to score against")
    return labels


def run(args: argparse.Namespace) -> int:
    from prinet.data.results import read_results_csv
    from prinet.deploy.detail import detail_path, read_detail_csv
    from prinet.plots import plot_confusion
    from prinet.score import format_score, score_results
    from prinet.score_plots import plot_flights
    from prinet.storage import write_json

    results = Path(args.results)
    out = Path(args.out) if args.out else results.with_name(results.stem + ".score.json")
    if out.exists() and not args.force:
        raise ValueError(f"--out {out}: exists; pass --force to overwrite it")
    rows = read_results_csv(results)
    if not rows:
        raise ValueError(f"--results {results}: no rows (an empty results file scores nothing)")
    labels = _labels(args)
    detail_file = Path(args.detail) if args.detail else detail_path(results)
    detail = read_detail_csv(detail_file) if (args.detail or detail_file.is_file()) else None
    score = score_results(rows, labels, detail, where=f"--results {results}")
    score |= {"results": str(results), "detail": str(detail_file) if detail is not None else None}
    write_json(out, score)
    plots = confusion = None
    if args.plots != "none":
        plots = Path(args.plots) if args.plots else results.with_name(results.stem + ".plots")
        plot_flights(rows, labels, detail, plots)
        if score["classification"]:
            confusion = out.with_name(f"{out.stem}_confusion.png")
            plot_confusion({"every label": score["classification"]}, confusion, f"{results.name}: classes")
    print(format_score(score))
    summary = {"out": str(out), "plots": None if plots is None else str(plots)}
    print(json.dumps(summary | ({"confusion_png": str(confusion)} if confusion else {})))
    return 0
