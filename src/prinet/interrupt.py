"""SIGINT and SIGTERM stop every long command the same way: an :class:`Interrupted` exception.

``prinet.cli.main`` runs each command inside :func:`stop_on_signals`: the first SIGINT (Ctrl-C) or SIGTERM (a
scheduler, ``timeout``, ``kill``) raises :class:`Interrupted` wherever the main thread is, so ``finally``
blocks run (worker pools are terminated, temporary files removed) and the command exits 130 or 143 with one
line saying what was kept. It is a ``BaseException``: no ``except Exception`` swallows it, and Lightning,
which turns a ``KeyboardInterrupt`` into ``sys.exit(1)`` and a SIGTERM into a ``SystemExit`` with code 0,
re-raises it after its own teardown. A second signal during that cleanup acts at once (default handlers).
Worker processes ignore SIGINT (:func:`starting_workers`, :func:`ignore_sigint`): the terminal sends Ctrl-C
to the whole process group, and the parent stops them.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    """A SIGINT or SIGTERM arrived; ``exit_code`` is the shell's convention, 128 + the signal number."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(signal.Signals(self.signum).name)

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def _raise_interrupted(signum: int, frame) -> None:
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    raise Interrupted(signum)


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted`; the old handlers come back after."""
    old = {s: signal.signal(s, _raise_interrupted) for s in SIGNALS}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


@contextlib.contextmanager
def starting_workers() -> Iterator[None]:
    """Start worker processes inside this block: they inherit SIGINT ignored from their first instruction (an
    ignored signal stays ignored across exec, a handler does not), so a Ctrl-C while they import prints no
    traceback of theirs. The block lasts the milliseconds the processes take to start."""
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def ignore_sigint() -> None:
    """Initializer of worker processes (also those a pool restarts): Ctrl-C reaches the parent, which stops
    the pool."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
