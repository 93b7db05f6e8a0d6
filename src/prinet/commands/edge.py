"""prinet edge: the edge device's pipeline over a dataset folder, latents to a ``prinet serve`` server."""

from __future__ import annotations

import argparse

from prinet.commands.options import above, non_negative, positive
from prinet.commands.predict import add_pipeline_arguments

HELP = "preprocess + encode each frame, stream latents to a server, track its positions -> mmaud_results.csv"
EXAMPLES = """
  prinet edge --run runs/prinet --data /mmaud/val --server tcp://127.0.0.1:5555 --out mmaud_results.csv
  prinet edge --run runs/prinet --data data/quick --split test --server tcp://gpu-box:5555 --dtype i8 --out e.csv
  prinet edge --run runs/prinet --data data/quick --server tcp://10.0.0.2:5555 --auth keys/ --out e.csv
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_pipeline_arguments(p, track="causal")
    p.add_argument("--server", required=True, help="server address, e.g. tcp://127.0.0.1:5555")
    p.add_argument(
        "--dtype", choices=["f32", "f16", "i8"], default="f32", help="latent payload (default f32)"
    )
    p.add_argument("--window", type=positive, default=8, help="requests in flight at most (default 8)")
    p.add_argument("--timeout", type=above(0.0), default=2.0, help="seconds before resending (default 2)")
    p.add_argument(
        "--retries", type=non_negative, default=10, help="resends in a row without reply (default 10)"
    )
    p.add_argument("--auth", help="CURVE keys folder of `prinet keys` (client.key_secret, server.key)")


def run(args: argparse.Namespace) -> int:
    from prinet.commands.predict import check_out, finish, progress
    from prinet.deploy.client import LatentClient
    from prinet.deploy.edge import run_edge
    from prinet.deploy.pipeline import open_pipeline

    check_out(args)
    deployment, pipeline, queries = open_pipeline(
        args.run, args.data, args.cache, args.engine, args.onnx, args.split, args.template, args.every_frame
    )
    with LatentClient(args.server, args.window, args.timeout, args.retries, args.auth) as client:
        result = run_edge(pipeline, progress(queries.samples, args, "edge"), client, args.dtype)
    return finish(args, result, queries, deployment)
