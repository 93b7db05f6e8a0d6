"""The run store of the experiments: every training configuration trained once, found again by what it is.

A :class:`RunSpec` names a configuration (variant, seed, latent width k, IB weight beta, split); the store turns
it into the exact :class:`~prinet.train.fit.RunRequest` it trains (the profile's model and training configs
with those fields changed, nothing else), and files the run under a directory named after it and a hash of
that request's canonical description (``runs/prinet-k32-seed0-sequence-1f0c9a2b``), so two experiments that
need the same configuration share one run, and a changed default recipe trains into new directories instead
of mixing with old runs.

Fusion variants train in two stages exactly as ``prinet train --stages auto`` does
(:func:`prinet.train.stages.stage1_request` / :func:`~prinet.train.stages.stage2_request`), except that their
stage-1 runs are store runs of their own: the Image Only and Depth Only runs of a seed are shared by every
fusion model, k and beta of that seed (single-modality variants have no bottleneck and no KL term, so k and
beta do not change them and are left out of their description). Every call resumes: a finished run is reused
(:func:`prinet.train.run.finished`), a killed one continues from its ``last.ckpt``, one killed before its first
checkpoint starts again. Evaluations are stored in the run (``eval/<tag>.json``) and reused. Several processes
(a cluster's array tasks, :mod:`prinet.experiments.jobs`) may share one store: a run trains under an exclusive
claim (:meth:`RunStore.claim`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import logging
import os
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from prinet.config import config_hash, to_dict
from prinet.models import ModelConfig, variant
from prinet.preprocess.dataset import NoiseConfig
from prinet.storage import atomic_write
from prinet.train.config import HardwareConfig, TrainConfig

log = logging.getLogger(__name__)
NO_NOISE = NoiseConfig()


@dataclass(frozen=True)
class RunSpec:
    """One training configuration of an experiment.

    ``latent_dim`` / ``beta``: ``None`` keeps the profile's (k, the IB weight); ``split_by``: ``sequence`` or
    ``frame``. Build it with :func:`spec`, which drops k and beta from single-stage (single-modality) variants.
    """

    model: str
    seed: int
    latent_dim: int | None = None
    beta: float | None = None
    split_by: str = "sequence"

    @property
    def label(self) -> str:
        """A readable name: ``prinet-k32-seed0-sequence``."""
        k = f"-k{self.latent_dim}" if self.latent_dim is not None else ""
        beta = f"-beta{self.beta:g}" if self.beta is not None else ""
        return f"{self.model}{k}{beta}-seed{self.seed}-{self.split_by}"


def spec(
    model: str,
    seed: int,
    latent_dim: int | None = None,
    beta: float | None = None,
    split_by: str = "sequence",
) -> RunSpec:
    """A canonical :class:`RunSpec`: single-stage variants (no bottleneck, no KL) ignore k and beta."""
    if not variant(model).stage1:
        latent_dim, beta = None, None
    return RunSpec(model, seed, latent_dim, beta, split_by)


def stage1_specs(run: RunSpec) -> dict[str, RunSpec]:
    """The stage-1 runs (``{role: spec}``) a fusion spec trains from; ``{}`` for a single-stage variant."""
    from prinet.models import STAGE1_ROLES

    return {
        role: spec(STAGE1_ROLES[role].variant, run.seed, split_by=run.split_by)
        for role in variant(run.model).stage1
    }


def with_stage1(specs: list[RunSpec]) -> list[RunSpec]:
    """``specs`` and the stage-1 runs they need, each once, stage-1 runs before the runs that use them."""
    out: dict[RunSpec, None] = {}
    for s in specs:
        for dep in stage1_specs(s).values():
            out.setdefault(dep)
        out.setdefault(s)
    return list(out)


@dataclass(frozen=True)
class StoreConfig:
    """What every run of a store shares: the cache, the profile's configs, hardware, the protocol.

    ``train_changes``: TrainConfig fields changed for every run (the documented ``--max-steps`` override of
    small test runs); ``cv``: train every run as ``n_folds``-fold cross-validation (the paper profile).
    """

    cache: Path
    model: ModelConfig
    train: TrainConfig
    hardware: HardwareConfig = HardwareConfig()
    cv: bool = False
    progress: bool = False


class RunBusy(ValueError):
    """The run is being trained by another process (it holds the run's claim)."""


class RunStore:
    """Runs under ``root``, keyed by :meth:`key`; :meth:`train` trains or reuses, :meth:`evaluate` likewise.

    Safe with several writers on one (shared) file system: a run trains under its claim (:meth:`claim`).
    ``gather_only``: never train (a run that is not finished is an error naming it)."""

    def __init__(self, root: str | Path, config: StoreConfig, gather_only: bool = False) -> None:
        self.root, self.config, self.gather_only = Path(root), config, gather_only
        self.trained: list[RunSpec] = []  # what this process trained (tests and progress read it)
        self.reused: list[RunSpec] = []

    @contextlib.contextmanager
    def claim(self, run: RunSpec) -> Iterator[None]:
        """Hold the exclusive claim on ``run`` (``fcntl.flock`` on ``ROOT/KEY.lock``, released by the kernel
        however the holder ends); a run claimed by another process is :class:`RunBusy`, naming the holder."""
        self.root.mkdir(parents=True, exist_ok=True)
        path = self.root / f"{self.key(run)}.lock"
        with open(path, "a+") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                f.seek(0)
                holder = f.read().strip() or "another process"
                raise RunBusy(
                    f"{self.key(run)}: being trained by {holder}; a run is trained by one task at a time (when "
                    "that one ends, or is killed, run this task again: the run resumes from its last.ckpt)"
                ) from None
            f.seek(0)
            f.truncate()
            f.write(
                f"pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%d %H:%M:%S')}\n"
            )
            f.flush()
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def canonical(self, run: RunSpec) -> RunSpec:
        """``run`` with a k or beta equal to the profile's written as ``None``, so that ``k=32`` and "the
        profile's k" are one run."""
        k = None if run.latent_dim == self.config.model.latent_dim else run.latent_dim
        beta = None if run.beta == self.config.train.beta else run.beta
        return spec(run.model, run.seed, k, beta, run.split_by)

    def label(self, run: RunSpec) -> str:
        """A readable name with the effective k of a fusion variant: ``prinet-k32-seed0-sequence``."""
        run = self.canonical(run)
        if variant(run.model).stage1 and run.latent_dim is None:
            run = dataclasses.replace(run, latent_dim=self.config.model.latent_dim)
        return run.label

    def train_config(self, run: RunSpec) -> TrainConfig:
        changes: dict = {"seed": run.seed, "split_by": run.split_by}
        if run.beta is not None:
            changes["beta"] = run.beta
        return dataclasses.replace(self.config.train, **changes)

    def model_config(self, run: RunSpec) -> ModelConfig:
        if run.latent_dim is None:
            return self.config.model
        return dataclasses.replace(self.config.model, latent_dim=run.latent_dim)

    def description(self, run: RunSpec) -> dict:
        """The canonical description of a run: variant, model and training configs, protocol, and the cache."""
        return {
            "model": run.model,
            "model_config": to_dict(dataclasses.replace(self.model_config(run), variant=None)),
            "train": to_dict(self.train_config(run)),
            "cv": self.config.cv,
            "cache": str(Path(self.config.cache).resolve()),
            "stage1": {r: self.key(s) for r, s in stage1_specs(run).items()},
        }

    def key(self, run: RunSpec) -> str:
        """The run's directory name: its label and a hash of :meth:`description`."""
        return f"{self.label(run)}-{config_hash(self.description(self.canonical(run)))[:8]}"

    def path(self, run: RunSpec) -> Path:
        return self.root / self.key(run)

    def finished(self, run: RunSpec) -> bool:
        from prinet.train.run import finished

        return finished(self.path(run))

    def request(self, run: RunSpec):
        from prinet.train.fit import RunRequest

        return RunRequest(
            self.config.cache,
            run.model,
            self.model_config(run),
            train=self.train_config(run),
            hardware=self.config.hardware,
            resume=True,
            progress=self.config.progress,
        )

    def _fit(self, out: Path, request) -> None:
        from prinet.train.crossval import fit_cv
        from prinet.train.fit import fit_run

        if self.config.cv:
            fit_cv(out, request)
        else:
            fit_run(out, request)

    def train(self, run: RunSpec) -> Path:
        """Train ``run`` (its stage-1 runs first) unless finished; returns its directory."""
        from prinet.train.fit import resolve_model_config
        from prinet.train.stages import stage2_request

        run = self.canonical(run)
        out = self.path(run)
        if self.finished(run):
            if run not in self.reused:
                self.reused.append(run)
            return out
        if self.gather_only:
            raise ValueError(f"{out}: not finished (gathering trains nothing)")
        init = {role: self.train(dep) for role, dep in stage1_specs(run).items()}
        with self.claim(run):
            if self.finished(run):  # another task finished it between the check and the claim
                self.reused.append(run)
                return out
            out.mkdir(parents=True, exist_ok=True)
            atomic_write(
                out / "spec.json", json.dumps(self.description(run), indent=1, sort_keys=True) + "\n"
            )
            request = self.request(run)
            if init:
                from prinet.preprocess.cache import Cache

                model_config = resolve_model_config(Cache(self.config.cache), request.model_config)
                request = stage2_request(request, model_config, init, resume=True)
            t0 = time.perf_counter()
            self._fit(out, request)
        self.trained.append(run)
        log.info("%s: trained in %.0f s", out.name, time.perf_counter() - t0)
        return out

    def evaluate(self, run: RunSpec, noise: NoiseConfig = NO_NOISE):
        """The run's test :class:`~prinet.train.records.EvalResult` under ``noise``, stored and reused."""
        from prinet.train import evaluate_run
        from prinet.train.evaluate import eval_tag
        from prinet.train.records import read_eval, write_eval

        out = self.train(run)
        path = out / "eval" / f"{eval_tag('test', noise)}.json"
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            write_eval(path, evaluate_run(out, self.config.cache, noise))
        return read_eval(path)


__all__ = ["RunBusy", "RunSpec", "RunStore", "StoreConfig", "spec", "stage1_specs", "with_stage1"]
