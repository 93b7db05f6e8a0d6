"""The server: a ZeroMQ ROUTER that regresses positions, and classifies, from the latents edges send (section II).

Each turn of the loop takes every request waiting (up to ``max_batch``), validates each
(:func:`prinet.deploy.codec.decode_request`; wire versions 1, 2 and 3 may be mixed), runs the valid ones through
the server part in one batch, and sends the replies in arrival order, each in its request's version (only a
version-3 reply carries the class), so each client gets its replies in the order it asked. A malformed message
gets an error reply (or, when it cannot even be routed back, is dropped) and the server carries on; messages over
:data:`~prinet.deploy.codec.MAX_MESSAGE_BYTES` are refused by ZeroMQ itself. With ``auth_dir``, only clients
holding a key pair whose public key is in that folder are heard (CURVE).

:func:`serve_workers` puts several server processes behind one address: the parent binds the address and
forwards each request to the worker chosen by its client's identity, so one client is always served by the
same worker and its replies stay in order.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import signal
import tempfile
import threading
import time
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zmq

from prinet.deploy.codec import (
    MAX_MESSAGE_BYTES,
    WireError,
    decode_request,
    encode_error,
    encode_reply,
    wire_version,
)
from prinet.deploy.keys import server_keys

log = logging.getLogger(__name__)
POLL_MS = 100


@dataclass(frozen=True)
class ServeConfig:
    """``bind`` address; ``max_batch``: requests regressed together at most; ``log_every_s``: statistics
    period; ``auth_dir``: CURVE keys (``prinet keys``), ``None`` for an open server."""

    bind: str
    max_batch: int = 256
    log_every_s: float = 10.0
    auth_dir: Path | None = None

    def __post_init__(self) -> None:
        if self.max_batch < 1 or self.log_every_s <= 0:
            raise ValueError(f"serve: expected max_batch >= 1 and log_every_s > 0, found {self}")


class Stats:
    """Counts and server-side latencies (receipt to reply) of the requests served."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.requests = self.errors = self.batches = 0
        self.latency_s: deque[float] = deque(maxlen=100_000)

    def summary(self) -> dict:
        elapsed = max(time.perf_counter() - self.t0, 1e-9)
        lat = np.asarray(self.latency_s) * 1e3
        p50, p99 = np.percentile(lat, [50, 99]) if lat.size else (float("nan"),) * 2
        return {
            "requests": self.requests,
            "errors": self.errors,
            "batches": self.batches,
            "mean_batch": self.requests / max(self.batches, 1),
            "latents_per_s": self.requests / elapsed,
            "latency_p50_ms": float(p50),
            "latency_p99_ms": float(p99),
        }

    def line(self) -> str:
        s = self.summary()
        return (
            f"served {s['requests']} latents ({s['errors']} malformed) at {s['latents_per_s']:.0f}/s, "
            f"mean batch {s['mean_batch']:.1f}, latency p50 {s['latency_p50_ms']:.2f} ms "
            f"p99 {s['latency_p99_ms']:.2f} ms"
        )


def handle_messages(
    engine, k: int, messages: list[list[bytes]], hops: int = 1, classes: tuple[int, ...] = ()
) -> tuple[list, int]:
    """Replies (multipart, in order) to ``messages`` as a ROUTER received them, and how many were malformed.

    ``hops``: routing frames before the payload (1: a client's identity; 2: a forwarding parent's identity
    and the client's). One empty delimiter frame after them (a REQ client) is kept in the reply. Each reply is
    in its request's wire version (v1 requests go in with ``empty`` False and get no sigma back; v3 replies
    add the class id ``classes[argmax probs]`` and ``probs``, -1 and none when ``probs`` is None).
    Shapes: engine(z (B, k), y_img (B, 3), box (B, 2), empty (B,) bool) -> pos (B, 3), sigma (B, 3),
    probs (B, len(classes)) or None (no class head).
    """
    replies: list = [None] * len(messages)
    valid, errors = [], 0
    for i, frames in enumerate(messages):
        if len(frames) <= hops:
            replies[i], errors = [], errors + 1  # nothing to route a reply with: dropped
            continue
        prefix, body = frames[:hops], frames[hops:]
        if len(body) > 1 and len(body[0]) == 0:
            prefix, body = prefix + [b""], body[1:]
        try:
            if len(body) != 1:
                raise WireError(
                    f"message: expected one payload frame, found {len(body)}", None, wire_version(body[0])
                )
            valid.append((i, decode_request(body[0], k)))
            replies[i] = prefix
        except WireError as exc:
            replies[i], errors = prefix + [encode_error(exc.seq, str(exc), exc.version)], errors + 1
    if valid:
        requests = [r for _, r in valid]
        pos, sigma, probs = engine(
            np.stack([r.z for r in requests]),
            np.asarray([r.y_img for r in requests], np.float32),
            np.asarray([r.box for r in requests], np.float32),
            np.asarray([r.empty for r in requests], bool),
        )
        pos, sigma = np.asarray(pos, np.float32), np.asarray(sigma, np.float32)
        if pos.shape != (len(valid), 3) or sigma.shape != pos.shape:
            raise ValueError(
                f"engine: expected pos and sigma ({len(valid)}, 3), found {pos.shape}, {sigma.shape}"
            )
        if probs is None:
            probs = np.zeros((len(valid), 0), np.float32)
        probs = np.asarray(probs, np.float32)
        if probs.shape != (len(valid), len(classes)):
            raise ValueError(
                f"engine: expected probs ({len(valid)}, {len(classes)}) for classes {list(classes)}, "
                f"found {probs.shape}"
            )
        for (i, request), p, s, c in zip(valid, pos, sigma, probs):
            v = request.version
            problem = "position: not finite" if not np.isfinite(p).all() else None
            if v >= 2 and problem is None and not (np.isfinite(s).all() and (s >= 0).all()):
                problem = "sigma: expected 3 finite values >= 0"
            if v == 3 and problem is None and not np.isfinite(c).all():
                problem = "probs: not finite"
            if problem is None:
                class_id, c = (int(classes[int(c.argmax())]), c) if v == 3 and len(c) else (-1, None)
                message = encode_reply(request.seq, p, s if v >= 2 else None, v, class_id, c)
            else:
                message, errors = encode_error(request.seq, problem, request.version), errors + 1
            replies[i] = replies[i] + [message]
    return [r for r in replies if r], errors


def bind_socket(context: zmq.Context, config: ServeConfig, kind: int = zmq.ROUTER) -> zmq.Socket:
    """A socket bound to ``config.bind`` with the message size limit and, with ``auth_dir``, CURVE on."""
    sock = context.socket(kind)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES + 4096)  # frame overhead included
    if config.auth_dir is not None:
        sock.curve_publickey, sock.curve_secretkey = server_keys(config.auth_dir)
        sock.curve_server = True
    try:
        sock.bind(config.bind)
    except zmq.ZMQError as exc:
        sock.close()
        raise OSError(f"--bind {config.bind}: {exc}") from None
    return sock


def start_auth(context: zmq.Context, auth_dir: Path | None):
    """The authenticator thread accepting the public keys in ``auth_dir`` (``None``: no authentication)."""
    if auth_dir is None:
        return None
    from zmq.auth.thread import ThreadAuthenticator

    auth = ThreadAuthenticator(context, log=logging.getLogger("prinet.deploy.auth"))
    auth.start()
    auth.configure_curve(domain="*", location=str(auth_dir))
    return auth


def serve(
    engine,
    k: int,
    config: ServeConfig,
    should_stop: Callable[[], bool],
    hops: int = 1,
    ready=None,
    classes: tuple[int, ...] = (),
) -> dict:
    """Serve until ``should_stop()``; returns the final statistics (see :class:`Stats`). ``ready(endpoint)`` is
    called once bound (``tcp://127.0.0.1:*`` binds a free port); ``engine`` and ``classes`` as
    :func:`handle_messages` takes them."""
    context = zmq.Context()
    auth = start_auth(context, config.auth_dir)
    sock = bind_socket(context, config)
    stats, last_log = Stats(), time.perf_counter()
    if ready is not None:
        ready(sock.last_endpoint.decode())
    try:
        while not should_stop():
            if sock.poll(POLL_MS, zmq.POLLIN):
                t_recv = time.perf_counter()
                messages = []
                while len(messages) < config.max_batch:
                    try:
                        messages.append(sock.recv_multipart(zmq.NOBLOCK))
                    except zmq.Again:
                        break
                replies, errors = handle_messages(engine, k, messages, hops, classes)
                for reply in replies:
                    sock.send_multipart(reply)
                done = time.perf_counter()
                stats.requests += len(messages)
                stats.errors += errors
                stats.batches += 1
                stats.latency_s.extend([done - t_recv] * len(messages))
            if time.perf_counter() - last_log >= config.log_every_s and stats.requests:
                log.info(stats.line())
                last_log = time.perf_counter()
    finally:
        sock.close(linger=0)
        if auth is not None:
            auth.stop()
        context.term()
    log.info("stopped: %s", stats.line())
    return stats.summary()


class StopEvent(threading.Event):
    """An event set by SIGINT or SIGTERM; ``signum`` is the signal that set it (0: none yet)."""

    signum = 0


def stop_on_signals() -> StopEvent:
    """A :class:`StopEvent` set by SIGINT or SIGTERM (installed for the calling process): the server finishes
    the batch in hand and replies before it stops, instead of raising wherever it is."""
    stop = StopEvent()

    def handler(signum: int, frame) -> None:
        stop.signum = signum
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    return stop


def _worker_main(
    run: str, engine: str, onnx_dir: str | None, address: str, config: ServeConfig, bound
) -> None:
    from prinet.deploy.engine import load_deployment, server_engine

    stop = stop_on_signals()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    deployment = load_deployment(run)
    part = server_engine(deployment, engine, onnx_dir).locate  # type: ignore[arg-type]
    worker = ServeConfig(address, config.max_batch, config.log_every_s, None)
    serve(part, deployment.k, worker, stop.is_set, 2, lambda _: bound.set(), deployment.classes)


def _check_alive(procs: list) -> None:
    dead = [i for i, p in enumerate(procs) if not p.is_alive()]
    if dead:
        raise OSError(f"serve: worker {dead[0]} exited (code {procs[dead[0]].exitcode})")


def serve_workers(
    run: str | Path,
    engine: str,
    onnx_dir: str | Path | None,
    config: ServeConfig,
    workers: int,
    should_stop: Callable[[], bool],
    ready=None,
) -> None:
    """``workers`` server processes behind ``config.bind`` (see the module docstring)."""
    ctx = mp.get_context("spawn")
    with tempfile.TemporaryDirectory(prefix="prinet-serve-") as tmp:
        addresses = [f"ipc://{Path(tmp) / f'worker{i}.sock'}" for i in range(workers)]
        bound = [ctx.Event() for _ in addresses]
        procs = [
            ctx.Process(
                target=_worker_main,
                args=(str(run), engine, None if onnx_dir is None else str(onnx_dir), a, config, b),
                daemon=True,
            )
            for a, b in zip(addresses, bound)
        ]
        for p in procs:
            p.start()
        context = zmq.Context()
        auth = start_auth(context, config.auth_dir)
        front = bind_socket(context, config)
        backs = []
        for a in addresses:
            back = context.socket(zmq.DEALER)
            back.setsockopt(zmq.LINGER, 0)
            back.connect(a)
            backs.append(back)
        poller = zmq.Poller()
        for s in (front, *backs):
            poller.register(s, zmq.POLLIN)
        try:
            while not all(b.is_set() for b in bound) and not should_stop():  # workers load their models
                _check_alive(procs)
                time.sleep(0.05)
            log.info("serving %s with %d workers", config.bind, workers)
            if ready is not None:
                ready(front.last_endpoint.decode())
            while not should_stop():
                for sock, _ in poller.poll(POLL_MS):
                    if sock is front:
                        frames = front.recv_multipart()
                        backs[zlib.crc32(frames[0]) % workers].send_multipart(frames)
                    else:
                        front.send_multipart(sock.recv_multipart())
                _check_alive(procs)
        finally:
            for s in (front, *backs):
                s.close(linger=0)
            if auth is not None:
                auth.stop()
            context.term()
            for p in procs:
                if p.is_alive():
                    p.terminate()
            for p in procs:
                p.join(timeout=10)
                if p.is_alive():
                    p.kill()
                    p.join()
