"""The ``prinet`` command: a thin dispatcher over ``prinet.commands.<name>`` modules.

Each command module defines ``HELP`` (one line), ``EXAMPLES`` (shown by ``--help``), ``add_arguments(parser)``
and ``run(args) -> int``, and keeps heavy imports (torch, cv2) inside ``run`` so ``prinet --help`` stays fast.
A long command may also define ``kept(args) -> str``: what an interruption leaves and how to continue.
Exit codes (docs/errors.md): 0 ok, 1 failed, 2 bad usage, 130 / 143 stopped by SIGINT / SIGTERM. Errors print
one line naming what and where; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys

from prinet.interrupt import Interrupted, stop_on_signals

# Order is the order shown by `prinet --help`.
COMMANDS = (
    "simulate",
    "inspect",
    "preprocess",
    "train",
    "evaluate",
    "export",
    "serve",
    "keys",
    "edge",
    "predict",
    "score",
    "demo",
    "experiment",
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # bad usage: exit 2 with one line
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="prinet",
        description="PRI-Net: 3D UAV localization from stereo fisheye + LiDAR (simulate, preprocess, train, deploy).",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"prinet.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"prinet.commands.{name}":
                raise
            continue  # not built yet
        p = sub.add_parser(
            name,
            help=mod.HELP,
            description=mod.HELP,
            epilog="examples:\n" + mod.EXAMPLES.strip("\n"),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _kept=getattr(mod, "kept", None))
    return parser


def one_line(exc: BaseException) -> str:
    """An exception's message on one line (a library's multi-line message is joined with '; ')."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return "; ".join(lines) or type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = getattr(args, "debug", False)
    logging.basicConfig(level=logging.DEBUG if debug else logging.INFO, format="%(message)s")
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    name = f"prinet {args.command}"
    try:
        with stop_on_signals():
            return int(args._run(args) or 0)
    except (Interrupted, KeyboardInterrupt) as exc:
        stop = exc if isinstance(exc, Interrupted) else Interrupted(signal.SIGINT)
        kept = args._kept(args) if args._kept else "nothing was written; run the same command again"
        print(f"{name}: stopped by {stop.name}; {kept}", file=sys.stderr)
        return stop.exit_code
    except (ValueError, OSError) as exc:  # bad input: one clear line, no traceback
        if debug:
            raise
        print(f"{name}: error: {one_line(exc)}", file=sys.stderr)
        return 1
    except MemoryError:
        if debug:
            raise
        print(
            f"{name}: error: out of memory (lower the sizes in the config; --debug shows where)",
            file=sys.stderr,
        )
        return 1
    except Exception as exc:  # a bug, not bad input: still one line and exit 1, the traceback on --debug
        if debug:
            raise
        print(
            f"{name}: failed: {type(exc).__name__}: {one_line(exc)} (--debug shows the traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
