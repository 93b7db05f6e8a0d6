"""Runs over a dataset folder: ``run_edge`` (latents to a server, positions and classes back) and ``run_predict``
(the same in one process, no network); both give MMAUD challenge result rows and a summary.

With f32 payloads both give the same positions and class probabilities bit for bit: the edge part runs per frame
in both, and the server part in fixed blocks (:data:`prinet.deploy.engine.PAD_ROWS`), whichever requests share a
batch. The edge classifies nothing itself: its class probabilities are the server's (wire version 3).

Shapes: positions (N, 3) metres, LiDAR frame; probs (N, C) in the run's class order
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import zmq

from prinet.data.results import ResultRow
from prinet.deploy.client import LatentClient
from prinet.deploy.codec import encode_request
from prinet.deploy.pipeline import EdgeFrame, EdgePipeline
from prinet.train.metrics import rmse_per_axis


@dataclass
class RunResult:
    """Per-frame result rows in frame order, their sigma (N, 3), the frames' labels (NaN when withheld), the run's
    summary numbers, the encoded frames themselves (``frame.empty``: no LiDAR point in its depth view) and their
    class probabilities (N, C) in the run's class order (``None``: the run has no class head)."""

    rows: list[ResultRow]
    targets: np.ndarray
    summary: dict = field(default_factory=dict)
    frames: list[EdgeFrame] = field(default_factory=list)
    sigma: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    probs: np.ndarray | None = None

    @property
    def positions(self) -> np.ndarray:
        return np.asarray([r.position for r in self.rows], np.float64).reshape(-1, 3)

    @property
    def empty(self) -> np.ndarray:
        return np.asarray([f.empty for f in self.frames], bool)


def _rows(frames: list[EdgeFrame], positions: np.ndarray) -> list[ResultRow]:
    return [ResultRow(f.sequence, f.t, tuple(float(v) for v in p), None) for f, p in zip(frames, positions)]


def _percentiles_ms(values_s: Iterable[float]) -> dict:
    lat = np.asarray(list(values_s)) * 1e3
    if not lat.size:
        return {"latency_p50_ms": None, "latency_p99_ms": None}
    p50, p99 = np.percentile(lat, [50, 99])
    return {"latency_p50_ms": float(p50), "latency_p99_ms": float(p99)}


def per_axis_rmse(err: np.ndarray) -> dict | None:
    """``{x, y, z, mean}`` RMSE [m] of errors (N, 3); None for none."""
    if not len(err):
        return None
    rmse = dict(zip("xyz", map(float, rmse_per_axis(err, np.zeros_like(err)))))
    return rmse | {"mean": float(np.mean(list(rmse.values())))}


def rmse_summary(
    targets: np.ndarray, positions: np.ndarray, empty: np.ndarray, network: np.ndarray | None = None
) -> dict:
    """The summary's per-frame RMSE of answers ``positions`` (N, 3) against ``targets`` (N, 3; NaN: withheld), over
    every labelled frame and its parts with and without a LiDAR point (``empty`` (N,)); with ``network`` (the
    server's own answers, where the client answered the frames without a point otherwise), its RMSE there too."""
    labelled = np.isfinite(targets).all(axis=1)
    parts = {
        part: per_axis_rmse(positions[labelled & mask] - targets[labelled & mask])
        for part, mask in (("with_points", ~empty), ("no_points", empty))
    }
    if network is not None:
        parts["no_points_network"] = per_axis_rmse(network[labelled & empty] - targets[labelled & empty])
    return {
        "labelled": int(labelled.sum()),
        "rmse_m": per_axis_rmse(positions[labelled] - targets[labelled]),
        "rmse_parts_m": parts,
    }


def _summary(
    pipeline: EdgePipeline, frames: list[EdgeFrame], wall_s: float, targets: np.ndarray, positions: np.ndarray
) -> dict:
    n = len(frames)
    empty = np.asarray([f.empty for f in frames], bool)
    return {
        "frames": n,
        "empty_frames": int(empty.sum()),
        "skipped": dict(pipeline.skipped),
        "wall_s": wall_s,
        "frames_per_s": n / wall_s if wall_s > 0 else None,
        "seconds": dict(pipeline.seconds),
        **rmse_summary(targets, positions, empty),
    }


def run_predict(pipeline: EdgePipeline, samples: list, server) -> RunResult:
    """Every sample through the edge part, then the server part, in this process."""
    t0 = time.perf_counter()
    frames = list(pipeline.frames(samples))
    if not frames:
        return RunResult(
            [], np.zeros((0, 3)), _summary(pipeline, [], 0.0, np.zeros((0, 3)), np.zeros((0, 3)))
        )
    t1 = time.perf_counter()
    positions, sigma, probs = server.locate(
        np.stack([f.z for f in frames]),
        np.stack([f.y_img for f in frames]),
        np.stack([f.box for f in frames]),
        np.asarray([f.empty for f in frames], bool),
    )
    pipeline.seconds["regress"] += time.perf_counter() - t1
    targets = np.stack([f.target for f in frames]).astype(np.float64)
    positions = positions.astype(np.float64)
    summary = _summary(pipeline, frames, time.perf_counter() - t0, targets, positions)
    probs = None if probs is None else probs.astype(np.float64)
    return RunResult(_rows(frames, positions), targets, summary, frames, sigma.astype(np.float64), probs)


def run_edge(pipeline: EdgePipeline, samples: list, client: LatentClient, dtype: str = "f32") -> RunResult:
    """Every sample through the edge part, its latent to the server (``client``, wire version 3), positions,
    sigma and class probabilities back in order (a server whose classes are not the run's,
    ``pipeline.classes``, is an error).

    A thread preprocesses and encodes the frames while this one sends them and takes the replies as they
    arrive (an inproc socket wakes it for each new frame), so the latencies measured are the wire's.
    """
    t0 = time.perf_counter()
    frames: list[EdgeFrame] = []
    messages: queue.SimpleQueue = queue.SimpleQueue()
    stop, failure = threading.Event(), []
    address = f"inproc://edge-frames-{id(messages)}"
    wake = client.context.socket(zmq.PAIR)
    wake.bind(address)

    def produce() -> None:
        ping = client.context.socket(zmq.PAIR)
        ping.connect(address)
        try:
            for frame in pipeline.frames(samples):
                if stop.is_set():
                    return
                seq = len(frames)
                frames.append(frame)
                request = encode_request(
                    seq, frame.t, frame.z, frame.y_img, frame.box, dtype, empty=frame.empty
                )
                messages.put((seq, request))
                ping.send(b"", zmq.NOBLOCK)
        except BaseException as exc:  # handed to the sending thread, which re-raises it
            failure.append(exc)
        finally:
            messages.put(None)
            ping.send(b"", zmq.NOBLOCK)
            ping.close(linger=0)

    producer = threading.Thread(target=produce, name="edge-pipeline", daemon=True)
    producer.start()
    done = False
    try:
        while not done or client.pending:
            while not done and not client.full and not messages.empty():
                item = messages.get()
                if item is None:
                    done = True
                else:
                    client.submit(*item)
            if failure:
                raise failure[0]
            if client.wait(None if done else wake):
                while True:
                    try:
                        wake.recv(zmq.NOBLOCK)
                    except zmq.Again:
                        break
    finally:
        stop.set()
        producer.join(timeout=30)
        wake.close(linger=0)
    wall = time.perf_counter() - t0
    replies = [client.replies[i] for i in range(len(frames))]
    positions = np.asarray([r.pos for r in replies], np.float64).reshape(-1, 3)
    sigma = np.asarray([r.sigma for r in replies], np.float64).reshape(-1, 3)
    probs = _reply_probs(replies, pipeline.classes, client.address)
    targets = np.stack([f.target for f in frames]).astype(np.float64) if frames else np.zeros((0, 3))
    summary = _summary(pipeline, frames, wall, targets, positions)
    summary |= {
        "dtype": dtype,
        "bytes_per_frame": client.bytes_sent / max(len(frames), 1),
        "resends": client.resends,
        "duplicates_dropped": client.duplicates,
        **_percentiles_ms(client.latency_s.values()),
    }
    return RunResult(_rows(frames, positions), targets, summary, frames, sigma, probs)


def _reply_probs(replies: list, classes: tuple[int, ...], address: str) -> np.ndarray | None:
    """The class probabilities (N, C) of version-3 ``replies`` (``None`` for a run without classes), checked
    against the run's ``classes``: a server of another run answers other classes."""
    n = len(classes)
    for r in replies:
        if r.probs is None or len(r.probs) != n:
            found = "no class" if r.probs is None else f"{len(r.probs)} class probabilities"
            raise ValueError(
                f"--server {address}: request {r.seq} answered with {found}, the run has {n} classes "
                f"{list(classes)} (does the server serve this run?)"
            )
    if not n:
        return None
    probs = np.asarray([r.probs for r in replies], np.float64).reshape(-1, n)
    ids = np.asarray([r.class_id for r in replies], np.int64)
    want = np.asarray(classes, np.int64)[probs.argmax(axis=1)]
    wrong = np.flatnonzero(ids != want)
    if wrong.size:
        i = int(wrong[0])
        raise ValueError(
            f"--server {address}: request {replies[i].seq} answered class {ids[i]} where the run's most probable "
            f"class is {want[i]} (its classes, in order: {list(classes)}; does the server serve this run?)"
        )
    return probs


#: How the summary names its RMSE parts where the key does not say it plainly.
PART_NAMES = {"no_points_network": "no points, the network alone"}


def format_summary(summary: dict) -> str:
    """The human-readable lines of a run's summary."""
    skipped = ", ".join(f"{k} {v}" for k, v in summary["skipped"].items()) or "none"
    fps = summary["frames_per_s"]
    lines = [
        f"{summary['frames']} frames ({summary['empty_frames']} without a LiDAR point; {skipped} skipped) at "
        f"{fps or 0:.1f} frames/s"
    ]
    if "bytes_per_frame" in summary:
        lines.append(
            f"{summary['dtype']} latents: {summary['bytes_per_frame']:.1f} bytes/frame on the wire, latency "
            f"p50 {summary['latency_p50_ms'] or 0:.2f} ms p99 {summary['latency_p99_ms'] or 0:.2f} ms, "
            f"{summary['resends']} resends, {summary['duplicates_dropped']} duplicate replies dropped"
        )
    if summary["rmse_m"]:
        r = summary["rmse_m"]
        lines.append(
            f"per-frame RMSE on {summary['labelled']} labelled frames [m]: x {r['x']:.4f} y {r['y']:.4f} "
            f"z {r['z']:.4f} mean {r['mean']:.4f}"
            + "".join(
                f"; {PART_NAMES.get(part, part.replace('_', ' '))} {p['mean']:.4f}"
                for part, p in summary["rmse_parts_m"].items()
                if p is not None
            )
        )
    return "\n".join(lines)
