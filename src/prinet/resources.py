"""What this machine offers (memory, cores), and the up-front check that a configured size fits in it.

Sizes that scale memory (the simulator's lens scale, the cache's crop and depth sizes, shard sizes) are
checked against the memory available before any work starts, so a typo like ``lens_scale: 40`` is one line
naming the key and the memory it would need, not a ``MemoryError`` (or the kernel's OOM killer) minutes in.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


def available_memory() -> int:
    """Bytes of memory available to new allocations (``MemAvailable``; total physical memory elsewhere)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def cpu_count() -> int:
    """Cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def format_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024:
            return f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def check_memory(need: float, what: str, hint: str) -> None:
    """Refuse ``need`` bytes beyond the available memory: ``"<what> needs about X, Y available; <hint>"``."""
    have = available_memory()
    if need > have:
        raise ValueError(
            f"{what} needs about {format_bytes(need)} of memory, {format_bytes(have)} available; {hint}"
        )


def worker_count(asked: int, option: str = "--workers") -> int:
    """``asked`` worker processes, at most one per core: more would only compete for the cores and multiply
    the memory (each worker imports the whole stack), so they are lowered with a warning."""
    cores = cpu_count()
    if asked > cores:
        log.warning("%s %d: this machine has %d core(s); using %d process(es)", option, asked, cores, cores)
    return max(1, min(asked, cores))
