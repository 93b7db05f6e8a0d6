"""Hardware requests checked against this machine before anything starts or is written.

:func:`check_hardware` refuses a :class:`~prinet.train.config.HardwareConfig` this machine cannot run — a GPU
accelerator without a GPU, more devices than cores or GPUs (on CPU, Lightning starts one process per device:
``--devices 99`` would start 98 copies), several nodes without a launcher (they would wait for each other
forever), an unknown strategy or precision — with one line naming the option. :func:`check_device` does the
same for a single ``torch.device`` string (``evaluate --device``).
"""

from __future__ import annotations

import os

import torch

from prinet.resources import cpu_count
from prinet.train.config import HardwareConfig

ACCELERATORS = ("cpu", "gpu", "cuda", "mps", "auto")
PRECISIONS = (
    "32-true",
    "32",
    "64-true",
    "64",
    "16-mixed",
    "16",
    "bf16-mixed",
    "bf16",
    "16-true",
    "bf16-true",
)
# Set by torchrun, SLURM or an MPI launcher on every node of a multi-node job.
LAUNCHER_ENV = ("WORLD_SIZE", "NODE_RANK", "GROUP_RANK", "SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE")


def gpu_count() -> int:
    return torch.cuda.device_count() if torch.cuda.is_available() else 0


def _mps() -> bool:
    return bool(getattr(torch.backends, "mps", None) and torch.backends.mps.is_available())


def check_hardware(hw: HardwareConfig) -> None:
    """Refuse what this machine cannot run (see the module docstring); returns when Lightning may start."""
    from lightning.pytorch.strategies import StrategyRegistry

    if hw.accelerator not in ACCELERATORS:
        raise ValueError(f"--accelerator {hw.accelerator!r}: expected one of {', '.join(ACCELERATORS)}")
    gpus = gpu_count()
    if hw.accelerator == "cuda" and not gpus or hw.accelerator == "gpu" and not (gpus or _mps()):
        raise ValueError(
            f"--accelerator {hw.accelerator}: no GPU is visible to this process (torch.cuda.device_count() "
            "is 0); use --accelerator cpu"
        )
    if hw.accelerator == "mps" and not _mps():
        raise ValueError(
            "--accelerator mps: Apple's MPS backend is not available here; use --accelerator cpu"
        )
    kind = hw.accelerator if hw.accelerator != "auto" else ("gpu" if gpus or _mps() else "cpu")
    try:
        devices = hw.trainer_devices()
    except ValueError:
        raise ValueError(f"--devices {hw.devices!r}: expected a count, 'auto', or GPU ids like 0,1") from None
    if kind == "cpu":
        if isinstance(devices, list):
            raise ValueError(
                f"--devices {hw.devices}: device ids are for GPUs; on cpu give a count of processes"
            )
        have, what = cpu_count(), "CPU cores (on cpu each device is a training process)"
    else:
        have, what = (gpus or 1), "GPUs"
    if isinstance(devices, list):
        wrong = [d for d in devices if not 0 <= d < have]
        if wrong or not devices:
            raise ValueError(f"--devices {hw.devices}: this machine has {have} {what}, ids 0..{have - 1}")
    elif isinstance(devices, int) and not 1 <= devices <= have and devices != -1:
        raise ValueError(f"--devices {devices}: this machine has {have} {what}; expected 1..{have} or auto")
    elif isinstance(devices, str) and devices != "auto":
        raise ValueError(f"--devices {hw.devices!r}: expected a count, 'auto', or GPU ids like 0,1")
    if hw.num_nodes > 1 and not any(k in os.environ for k in LAUNCHER_ENV):
        raise ValueError(
            f"--num-nodes {hw.num_nodes}: several nodes need a launcher on each (torchrun --nnodes, SLURM); "
            f"none is set here ({', '.join(LAUNCHER_ENV)} are unset)"
        )
    strategies = ("auto", *sorted(StrategyRegistry.available_strategies()))
    if hw.strategy not in strategies:
        raise ValueError(f"--strategy {hw.strategy!r}: unknown (known: {', '.join(strategies)})")
    if hw.precision not in PRECISIONS:
        raise ValueError(f"--precision {hw.precision!r}: expected one of {', '.join(PRECISIONS)}")


def check_device(name: str, option: str = "--device") -> torch.device:
    """The ``torch.device`` of ``name`` when this machine has it (``cpu``, ``cuda``, ``cuda:1``, ``mps``)."""
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise ValueError(f"{option} {name!r}: not a device name (cpu, cuda, cuda:N, mps)") from None
    if device.type == "cuda":
        gpus = gpu_count()
        if device.index is not None and device.index >= gpus or not gpus:
            raise ValueError(
                f"{option} {name}: this machine has {gpus} CUDA GPU(s) visible; use --device cpu"
            )
    elif device.type == "mps" and not _mps():
        raise ValueError(f"{option} {name}: Apple's MPS backend is not available here; use --device cpu")
    elif device.type not in ("cpu", "cuda", "mps"):
        raise ValueError(f"{option} {name}: prinet runs on cpu, cuda or mps, found {device.type!r}")
    return device


def check_loader_workers(num_workers: int) -> None:
    """Refuse more DataLoader worker processes than cores (``TrainConfig.num_workers``, ``--num-workers``)."""
    if num_workers > cpu_count():
        raise ValueError(
            f"--num-workers {num_workers}: this machine has {cpu_count()} CPU cores; expected 0..{cpu_count()}"
        )
