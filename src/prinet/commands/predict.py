"""prinet predict: a dataset folder -> MMAUD ``mmaud_results.csv``, edge and server parts in one process."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from prinet.commands.options import positive

HELP = "positions for every paired frame of a dataset folder -> MMAUD mmaud_results.csv (no network)"
EXAMPLES = """
  prinet predict --run runs/prinet --data /mmaud/val --out mmaud_results.csv     # labels withheld: fine
  prinet predict --run runs/prinet --data data/quick --split test --out test.csv  # the run's test flights
  prinet predict --run runs/prinet --data data/quick --engine onnx --out onnx.csv  # graphs of `prinet export`
"""


def add_pipeline_arguments(p: argparse.ArgumentParser) -> None:
    """The options ``predict`` and ``edge`` share: the run, the data, what of it, the edge engine, the CSV."""
    p.add_argument("--run", required=True, help="run directory written by `prinet train`")
    p.add_argument(
        "--data", required=True, help="dataset folder (MMAUD layout + calib.yaml), split or sequence"
    )
    p.add_argument("--out", required=True, help="results CSV (MMAUD challenge format), written atomically")
    p.add_argument(
        "--split",
        choices=["all", "train", "val", "test"],
        default="all",
        help="only the sequences of this part of the run's split (default all sequences found)",
    )
    p.add_argument("--cache", help="cache whose manifest gives the preprocessing (default the run's)")
    p.add_argument(
        "--engine", choices=["torch", "onnx"], default="torch", help="edge part on (default torch)"
    )
    p.add_argument("--onnx", help="folder of `prinet export` (default RUN/onnx)")
    p.add_argument(
        "--threads",
        type=positive,
        default=1,
        help="torch threads (default 1: on a busy CPU two spin-waiting threads made a quick frame 9x slower)",
    )
    p.add_argument("--summary", help="also write the summary as JSON here")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.add_argument("--no-progress", action="store_true")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_pipeline_arguments(p)


def check_out(args: argparse.Namespace) -> None:
    """Refuse an existing --out (without --force) and set the torch thread count."""
    import torch

    if args.threads < 1:
        raise ValueError(f"--threads: expected >= 1, found {args.threads}")
    torch.set_num_threads(args.threads)
    if Path(args.out).exists() and not args.force:
        raise ValueError(f"--out {args.out}: exists; pass --force to overwrite it")


def progress(samples: list, args: argparse.Namespace, desc: str):
    from tqdm import tqdm

    return tqdm(samples, desc=desc, unit="frame", disable=args.no_progress, dynamic_ncols=True)


def finish(args: argparse.Namespace, result) -> int:
    """Write the CSV (and the summary JSON), print the summary."""
    from prinet.data.results import write_results_csv
    from prinet.deploy.edge import format_summary
    from prinet.storage import write_json

    write_results_csv(args.out, result.rows)
    if args.summary:
        write_json(args.summary, result.summary)
    print(format_summary(result.summary))
    print(json.dumps({"out": args.out, "frames": result.summary["frames"]}))
    return 0


def run(args: argparse.Namespace) -> int:
    from prinet.deploy.edge import run_predict
    from prinet.deploy.engine import server_engine
    from prinet.deploy.pipeline import open_pipeline

    check_out(args)
    deployment, pipeline, samples = open_pipeline(
        args.run, args.data, args.cache, args.engine, args.onnx, args.split
    )
    server = server_engine(deployment, args.engine, args.onnx)
    return finish(args, run_predict(pipeline, progress(samples, args, "predict"), server))
