"""A tiny simulated dataset, its quick-profile cache and a briefly trained PRI-Net run (with a class head), and a
run without a class head on the same cache, shared by the deployment tests (written once per session, read-only
afterwards)."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import threading
from pathlib import Path

import numpy as np
import pytest


@dataclasses.dataclass(frozen=True)
class DeployRun:
    data: Path
    cache: Path
    run: Path

    @property
    def test_args(self) -> list[str]:
        """``prinet predict`` / ``edge`` arguments: this run on its test flights."""
        return ["--run", str(self.run), "--data", str(self.data), "--split", "test", "--no-progress"]


@pytest.fixture(scope="session")
def deploy_run(tmp_path_factory) -> DeployRun:
    """4 quick flights of 1.5 s (cameras at 10 Hz), cached with the quick profile, PRI-Net trained 4 steps
    (ray targets, k = 32, a class head over the cache's classes: ``class_steps`` is on by default): one test
    flight, the rest train/val."""
    from prinet.data.sim.simulator import load_scenario, simulate
    from prinet.preprocess.build import build_cache
    from prinet.profiles import cache_profile
    from prinet.train import TrainConfig, train_run

    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.WARNING)
    root = tmp_path_factory.mktemp("deploy")
    quick = load_scenario("quick")
    clocks = dataclasses.replace(quick.clocks, camera_hz=10.0, label_hz=5.0)
    simulate(dataclasses.replace(quick, duration_s=1.5, clocks=clocks), root / "data", sequences=4, seed=4)
    build_cache(root / "data", root / "cache", cache_profile("quick"), workers=1, progress=False)
    train = TrainConfig(n_folds=2, batch_size=4, max_steps=4, log_every_n_steps=1)
    train_run(root / "run", root / "cache", "prinet", train=train, progress=False)
    _read_the_shade(root / "run", root / "cache")
    return DeployRun(root / "data", root / "cache", root / "run")


def _read_the_shade(run: Path, cache: Path) -> None:
    """Give the run's crop classifier a shade classifier, which 4 flights are too few to fit (a class needs 2
    training flights): fitted on every frame of the cache, each flight's halves in time two flights."""
    import torch

    from prinet.models.shade import ShadeClassifier
    from prinet.preprocess.cache import Cache
    from prinet.train.crop_class import (
        CROP_CLASSIFIER_FILE,
        _shade_cues,
        read_crop_classifier,
        save_crop_classifier,
    )

    found, path = Cache(cache), run / CROP_CLASSIFIER_FILE
    net = read_crop_classifier(path)
    rows = np.arange(len(found))
    features, covariates = _shade_cues(found, rows)
    seqs = found.sequences.astype(str)
    half = np.array([found.t[i] > np.median(found.t[seqs == s]) for i, s in enumerate(seqs)])
    groups = np.char.add(seqs, np.where(half, "/b", "/a"))
    ids = found.column("class_id").astype(np.int64)
    net.shade = ShadeClassifier.fit(net.classes, features, covariates, ids, groups)
    save_crop_classifier(path, net, torch.load(path, weights_only=True)["fit"])


@pytest.fixture(scope="session")
def plain_run(deploy_run) -> DeployRun:
    """``deploy_run``'s data and cache, PRI-Net trained 1 step without the class term: no class head (as the
    paper profile and runs from before classification)."""
    from prinet.train import TrainConfig, train_run

    run = deploy_run.run.parent / "plain"
    train = TrainConfig(n_folds=2, batch_size=4, max_steps=1, log_every_n_steps=1, class_steps=0)
    train_run(run, deploy_run.cache, "prinet", train=train, progress=False)
    return DeployRun(deploy_run.data, deploy_run.cache, run)


@pytest.fixture(scope="session")
def deployment(deploy_run):
    from prinet.deploy.engine import load_deployment

    deployment = load_deployment(deploy_run.run)
    _ = deployment.sigma  # calibrated once here, not inside a server thread at its first request
    _ = deployment.size_classifier  # fitted once here, as the sigma table
    return deployment


@pytest.fixture(scope="session")
def test_frames(deploy_run, deployment):
    """Every encoded frame of the tiny dataset (all sequences), with the in-process positions (predict)."""
    from prinet.data.mmaud import open_dataset
    from prinet.deploy.engine import TorchEdge
    from prinet.deploy.pipeline import EdgePipeline, select_samples

    ds = open_dataset(deploy_run.data)
    pipeline = EdgePipeline(deployment, ds.calib, TorchEdge(deployment))
    return list(pipeline.frames(select_samples(ds, deployment)))


@contextlib.contextmanager
def thread_server(deployment=None, auth_dir=None, engine=None, max_batch=256, k=None, classes=None):
    """``serve`` in a thread of this process on a free loopback port; yields its address, stops it after.
    ``engine``, ``k`` and ``classes`` default to the deployment's (a stand-in engine needs no model, nor torch;
    its classes default to none)."""
    from prinet.deploy.server import ServeConfig, serve

    if engine is None:
        from prinet.deploy.engine import TorchServer

        engine = TorchServer(deployment).locate
    if classes is None:
        classes = () if deployment is None else deployment.classes

    stop, ready, bound = threading.Event(), threading.Event(), []
    config = ServeConfig("tcp://127.0.0.1:*", max_batch=max_batch, auth_dir=auth_dir)

    def on_ready(endpoint: str) -> None:
        bound.append(endpoint)
        ready.set()

    thread = threading.Thread(
        target=serve,
        args=(engine, k or deployment.k, config, stop.is_set),
        kwargs={"ready": on_ready, "classes": classes},
        daemon=True,
    )
    thread.start()
    try:
        assert ready.wait(10), "server thread did not bind in 10 s"
        yield bound[0]
    finally:
        stop.set()
        thread.join(10)
        assert not thread.is_alive(), "server thread did not stop"


def request_reply(address: str, message: bytes | list[bytes], timeout_s: float = 5.0, curve=None):
    """One message from a fresh DEALER; the reply's last frame, or None after ``timeout_s``."""
    import zmq

    ctx = zmq.Context.instance()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    if curve is not None:
        sock.curve_publickey, sock.curve_secretkey, sock.curve_serverkey = curve
    sock.connect(address)
    try:
        try:  # a DEALER with no pipe would block its sender for ever (seen once under a full suite's load)
            sock.send_multipart(message if isinstance(message, list) else [message], zmq.NOBLOCK)
        except zmq.Again:
            return None
        if not sock.poll(int(timeout_s * 1000)):
            return None
        return sock.recv_multipart()[-1]
    finally:
        sock.close(linger=0)


def stacked(frames):
    """z, y_img, box of ``frames`` as (N, ...) arrays, the server part's inputs."""
    return (
        np.stack([f.z for f in frames]),
        np.stack([f.y_img for f in frames]),
        np.stack([f.box for f in frames]),
    )


def size_classes(deployment, frames, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The size decisions of ``frames`` (time order within a flight) at ``positions`` (N, 3), computed here (not by
    :mod:`prinet.track.classes` nor ``SizeClassifier.posterior``) from the run's size classifier's parameters:
    each frame's own class probabilities (N, C), and the running ones over its flight's frames up to it (N, C),
    a Gaussian of each class's published log size plus ``log_scale`` around the mean log size of those frames
    with a LiDAR point, of variance ``flight_sd^2 + frame_sd^2 / n``; NaN rows where there is no such frame."""
    from prinet.data.sim.uav import DRONE_TYPES

    size = deployment.size_classifier
    by_id = {t.class_id: t.size_m for t in DRONE_TYPES.values()}
    mu = np.log([math.sqrt(by_id[c][0] * by_id[c][1]) for c in deployment.classes]) + size.log_scale
    rect_from_lidar = np.asarray(deployment.loaded.target_space.rect_from_lidar).reshape(4, 4)
    z = np.asarray(positions, np.float64) @ rect_from_lidar[2, :3] + rect_from_lidar[2, 3]
    log_size = np.log(np.asarray([f.angular_size for f in frames]) * z)

    def posterior(m: float, n: int) -> np.ndarray:
        logit = -0.5 * (m - mu) ** 2 / (size.flight_sd**2 + size.frame_sd**2 / n)
        p = np.exp(logit - logit.max())
        return p / p.sum()

    own, running = np.full((2, len(frames), len(mu)), np.nan)
    for name in dict.fromkeys(f.sequence for f in frames):
        seen = []
        for i in (i for i, f in enumerate(frames) if f.sequence == name):
            if not frames[i].empty:
                own[i] = posterior(log_size[i], 1)
                seen.append(log_size[i])
            if seen:
                running[i] = posterior(float(np.mean(seen)), len(seen))
    return own, running


def looks_classes(deployment, frames) -> tuple[np.ndarray, np.ndarray]:
    """The crop classifier's log evidence of ``frames`` (time order within a flight), computed here (not by
    :mod:`prinet.track.classes` nor ``ShadeClassifier.log_evidence``) from the frames' probabilities and shade
    cues and the shade classifier's parameters: each frame's own (N, C), its crops' log probabilities plus its
    shade's, and the running one over its flight's frames up to it (N, C), the crops' mean log probabilities plus
    the shade's Gaussian of those frames' mean cues, of covariance ``flight_cov + frame_cov / n``, at its weight."""
    shade = deployment.crop_classifier.shade
    log_crops = np.log(np.stack([f.appearance for f in frames]))  # (N, C)
    cues = np.stack([f.shade for f in frames])  # (N, 9)

    def evidence(mean: np.ndarray, n: int) -> np.ndarray:
        cov = shade.flight_cov + shade.frame_cov / n + 0.01**2 * np.eye(6)
        r = mean[None, :6] - np.concatenate([[1.0], mean[6:] - shade.centre]) @ shade.coef  # (C, 6)
        return -0.5 * shade.weight * np.einsum("ci,ij,cj->c", r, np.linalg.inv(cov), r)

    own, running = np.empty((2, *log_crops.shape))
    for name in dict.fromkeys(f.sequence for f in frames):
        mine = [i for i, f in enumerate(frames) if f.sequence == name]
        for k, i in enumerate(mine):
            own[i] = log_crops[i] + evidence(cues[i], 1)
            upto = mine[: k + 1]
            running[i] = log_crops[upto].mean(axis=0) + evidence(cues[upto].mean(axis=0), len(upto))
    return own, running
