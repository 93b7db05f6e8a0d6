"""prinet export: a run's edge and server parts as ONNX graphs, parity-checked against PyTorch."""

from __future__ import annotations

import argparse
import json

from prinet.commands.options import above

HELP = "export a run's edge part and server part as ONNX (checked against PyTorch) for --engine onnx"
EXAMPLES = """
  prinet export --run runs/prinet --out runs/prinet/onnx     # edge.onnx, server.onnx, export.json
  prinet serve --run runs/prinet --engine onnx               # then serve (and edge/predict) with them
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", required=True, help="run directory written by `prinet train`")
    p.add_argument("--out", help="folder for the graphs (default RUN/onnx)")
    p.add_argument(
        "--atol", type=above(0.0), default=1e-4, help="largest ONNX vs PyTorch difference (default 1e-4)"
    )


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from prinet.deploy.engine import load_deployment
    from prinet.deploy.export import export_onnx

    deployment = load_deployment(args.run)
    report = export_onnx(deployment, args.out or Path(args.run) / "onnx", args.atol)
    print(json.dumps(report))
    return 0
