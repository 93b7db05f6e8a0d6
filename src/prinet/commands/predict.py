"""prinet predict: a dataset folder -> MMAUD ``mmaud_results.csv``, edge and server parts in one process.

Every paired frame goes through the model (one without a LiDAR point in its depth view too, flagged), and a
track per sequence (:mod:`prinet.track`, offline smoothing by default) answers every instant asked about: the
rows of ``--template``, every labelled instant, or ``--every-frame``. For a run with a class head every row also
gets its sequence's class (the Classification column; :mod:`prinet.deploy.instants`: offline over all its frames
with the default smoothing, causal with ``--track causal``, each frame's own with ``--no-track``). Beside the CSV,
``OUT.detail.csv`` holds each answer's sigma, its source (frame / track / extrapolated / none), its class
probability and the frame's own estimate, class and class probability.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from prinet.commands.options import positive

HELP = (
    "a position (sigma, class) at every instant of a dataset folder -> MMAUD mmaud_results.csv (no network)"
)
EXAMPLES = """
  prinet predict --run runs/prinet --data /mmaud/val --template val.csv --out mmaud_results.csv  # the template's rows
  prinet predict --run runs/prinet --data data/quick --split test --out test.csv  # every label of the test flights
  prinet predict --run runs/prinet --data data/quick --every-frame --out frames.csv  # every camera frame
  prinet predict --run runs/prinet --data data/quick --no-track --out per_frame.csv  # the frames' own answers
  prinet predict --run runs/prinet --data data/quick --engine onnx --out onnx.csv  # graphs of `prinet export`
"""


def add_pipeline_arguments(p: argparse.ArgumentParser, track: str = "smooth") -> None:
    """The options ``predict`` and ``edge`` share: the run, the data, what of it, the edge engine, the CSV, the
    instants to answer and the track (``track``: its default mode)."""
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
    asked = p.add_mutually_exclusive_group()
    asked.add_argument(
        "--template", help="a challenge template CSV (Sequence, Timestamp): answer exactly its rows, in order"
    )
    asked.add_argument("--every-frame", action="store_true", help="answer every camera frame")
    modes = p.add_mutually_exclusive_group()
    modes.add_argument(
        "--track",
        choices=["smooth", "causal", "none"],
        default=track,
        help=f"smooth: forward filter + RTS (looks ahead), the class from all of a flight's frames; causal: the "
        f"online filter, the class from the frames so far; none: the frames' own answers and classes only "
        f"(default {track})",
    )
    modes.add_argument("--no-track", dest="track", action="store_const", const="none", help="= --track none")
    p.add_argument("--motion", choices=["cv", "ca"], default="cv", help="track motion model (default cv)")
    p.add_argument(
        "--class-from",
        choices=["size", "head"],
        default="size",
        help="size: a flight's class from the size its boxes show at the estimated depth, where a frame has a "
        "LiDAR point (the class head elsewhere); head: the class head's probabilities only (default size)",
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


def finish(args: argparse.Namespace, result, queries, deployment) -> int:
    """Answer the queries from the frames' estimates, write the CSV, its side file (and the summary JSON), print
    the summary."""
    from prinet.data.results import write_results_csv
    from prinet.deploy.client_answers import client_cues, frame_answers, track_answers
    from prinet.deploy.detail import detail_path, write_detail_csv
    from prinet.deploy.edge import format_summary, rmse_summary
    from prinet.deploy.instants import order_as_template
    from prinet.storage import write_json

    cues = client_cues(result, deployment, args.class_from)
    answers = track_answers(result, queries, deployment, cues, args.track, args.motion)
    if queries.rows is not None and args.track != "none":
        answers = order_as_template(answers, queries.rows)
    summary = result.summary
    own = frame_answers(result, cues, args.track)
    if own is not result.positions:  # the frames without a point answered by their flight's box line
        summary = summary | rmse_summary(result.targets, own, result.empty, network=result.positions)
    summary = summary | {
        "answers": answers.counts(),
        "track": args.track,
        "motion": args.motion,
        "class_from": args.class_from if deployment.classes else None,
    }
    write_results_csv(args.out, answers.rows())
    write_detail_csv(detail_path(args.out), answers)
    if args.summary:
        write_json(args.summary, summary)
    print(format_summary(summary))
    counts = ", ".join(f"{k} {v}" for k, v in summary["answers"].items())
    print(f"{len(answers)} answers ({counts}) -> {args.out}, sigma and sources in {detail_path(args.out)}")
    print(json.dumps({"out": args.out, "frames": summary["frames"], "answers": summary["answers"]}))
    return 0


def run(args: argparse.Namespace) -> int:
    from prinet.deploy.edge import run_predict
    from prinet.deploy.engine import server_engine
    from prinet.deploy.pipeline import open_pipeline

    check_out(args)
    deployment, pipeline, queries = open_pipeline(
        args.run, args.data, args.cache, args.engine, args.onnx, args.split, args.template, args.every_frame
    )
    server = server_engine(deployment, args.engine, args.onnx)
    result = run_predict(pipeline, progress(queries.samples, args, "predict"), server)
    return finish(args, result, queries, deployment)
