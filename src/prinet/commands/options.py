"""Value types of command-line options shared by the commands: a bad value is a usage error (exit 2) naming
the option, raised by argparse before any work starts or any file is written.

``argparse`` prints ``prinet CMD: error: argument --workers: expected an integer >= 1, found '0'``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _number(kind: type, text: str) -> float | int:
    try:
        value = kind(text)
    except ValueError:
        noun = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"expected {noun}, found {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, found {text!r}")
    return value


def at_least(low: float, kind: type = int) -> Callable[[str], float | int]:
    """An option value of type ``kind`` that is ``>= low``."""

    def parse(text: str):
        value = _number(kind, text)
        if value < low:
            noun = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {noun} >= {low:g}, found {text!r}")
        return value

    return parse


def above(low: float) -> Callable[[str], float]:
    """A finite float option value ``> low``."""

    def parse(text: str) -> float:
        value = _number(float, text)
        if not value > low:
            raise argparse.ArgumentTypeError(f"expected a number > {low:g}, found {text!r}")
        return value

    return parse


def finite(text: str) -> float:
    """A finite float option value (``nan`` and ``inf`` are refused)."""
    return _number(float, text)


def fraction(text: str) -> float:
    """A probability or ratio in [0, 1]."""
    value = _number(float, text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], found {text!r}")
    return value


def steps(text: str) -> int:
    """A step budget: -1 (no limit) or an integer >= 1."""
    value = _number(int, text)
    if value == 0 or value < -1:
        raise argparse.ArgumentTypeError(f"expected -1 (no limit) or an integer >= 1, found {text!r}")
    return value


def share(text: str) -> tuple[int, int]:
    """``I/N``: share I of N, 1-based (SLURM ``--array=1-N`` gives ``$SLURM_ARRAY_TASK_ID`` = 1..N)."""
    index, sep, count = text.partition("/")
    try:
        i, n = int(index), int(count)
    except ValueError:
        i = n = 0
    if not sep or not 1 <= i <= n:
        raise argparse.ArgumentTypeError(f"expected I/N with 1 <= I <= N (1-based, e.g. 1/4), found {text!r}")
    return i, n


positive = at_least(1)
non_negative = at_least(0)


def add_hardware_arguments(p: argparse.ArgumentParser) -> None:
    """The Lightning options of the commands that train (``train``, ``experiment``) and ``--no-progress``."""
    p.add_argument("--accelerator", default="cpu", help="Lightning accelerator (cpu, gpu, auto; default cpu)")
    p.add_argument("--devices", default="1", help="Lightning devices: a count, 'auto', or ids '0,1'")
    p.add_argument("--num-nodes", type=positive, default=1)
    p.add_argument("--strategy", default="auto", help="Lightning strategy (auto, ddp, ...)")
    p.add_argument("--precision", default="32-true", help="Lightning precision (32-true, bf16-mixed, ...)")
    p.add_argument("--no-progress", action="store_true")


def hardware_from(args: argparse.Namespace):
    """The :class:`~prinet.train.HardwareConfig` of :func:`add_hardware_arguments`' options."""
    from prinet.train import HardwareConfig

    return HardwareConfig(args.accelerator, str(args.devices), args.num_nodes, args.strategy, args.precision)
