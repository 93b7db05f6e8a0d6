"""prinet serve: the server part of a run behind a ZeroMQ ROUTER (latents in, positions and classes out)."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from prinet.commands.options import above, positive

HELP = "serve a run's server part over ZeroMQ: latents from `prinet edge` in, positions (and classes) out"
EXAMPLES = """
  prinet serve --run runs/prinet                                    # tcp://127.0.0.1:5555
  prinet serve --run runs/prinet --bind tcp://0.0.0.0:5555 --auth keys/ --engine onnx --workers 2
"""
log = logging.getLogger("prinet.serve")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", required=True, help="run directory written by `prinet train`")
    p.add_argument("--bind", default="tcp://127.0.0.1:5555", help="address (default tcp://127.0.0.1:5555)")
    p.add_argument("--auth", help="CURVE keys folder of `prinet keys`: only clients with a key are heard")
    p.add_argument(
        "--engine", choices=["torch", "onnx"], default="torch", help="server part on (default torch)"
    )
    p.add_argument("--onnx", help="folder of `prinet export` (default RUN/onnx)")
    p.add_argument(
        "--cache",
        help="cache whose validation flights calibrate the sigma when RUN/uncertainty.json is missing",
    )
    p.add_argument(
        "--workers", type=positive, default=1, help="server processes behind the address (default 1)"
    )
    p.add_argument("--max-batch", type=positive, default=256, help="requests regressed together at most")
    p.add_argument("--log-every", type=above(0.0), default=10.0, help="seconds between statistics lines")


def run(args: argparse.Namespace) -> int:
    from prinet.deploy.engine import load_deployment, server_engine
    from prinet.deploy.server import ServeConfig, serve, serve_workers, stop_on_signals
    from prinet.interrupt import Interrupted

    if args.workers < 1:
        raise ValueError(f"--workers: expected >= 1, found {args.workers}")
    auth = Path(args.auth) if args.auth else None
    if auth is not None and not auth.is_dir():
        raise ValueError(f"--auth {auth}: not a folder (make keys with `prinet keys --out DIR`)")
    config = ServeConfig(args.bind, args.max_batch, args.log_every, auth)
    deployment = load_deployment(args.run, args.cache)
    # fails here, before binding, on a bad run
    part = server_engine(deployment, args.engine, args.onnx).locate
    stop = stop_on_signals()

    def ready(endpoint: str) -> None:
        info = {"serving": endpoint, "model": deployment.loaded.name, "k": deployment.k}
        info["classes"] = list(deployment.classes)  # the order of a version-3 reply's probabilities
        print(
            json.dumps(info | {"engine": args.engine, "workers": args.workers, "auth": bool(auth)}),
            flush=True,
        )

    if args.workers == 1:
        serve(part, deployment.k, config, stop.is_set, ready=ready, classes=deployment.classes)
    else:
        serve_workers(args.run, args.engine, args.onnx, config, args.workers, stop.is_set, ready=ready)
    if stop.signum:  # stopped like every long command (exit 130 / 143), after the pending replies went out
        raise Interrupted(stop.signum)
    return 0


def kept(args: argparse.Namespace) -> str:
    return "every request received was answered first; nothing to resume (edges resend what is unanswered)"
