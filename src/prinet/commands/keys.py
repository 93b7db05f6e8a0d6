"""prinet keys: CURVE key pairs for `prinet serve --auth` and `prinet edge --auth`."""

from __future__ import annotations

import argparse

HELP = "make a server and a client CURVE key pair (ZeroMQ certificates) for --auth"
EXAMPLES = """
  prinet keys --out keys/          # server.key(_secret), client.key(_secret)
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="folder for the certificates (must not hold keys already)")


def run(args: argparse.Namespace) -> int:
    from prinet.deploy.keys import create_keys

    for name, path in create_keys(args.out).items():
        print(f"{name}: {path}")
    return 0
