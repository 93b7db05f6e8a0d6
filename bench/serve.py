"""Load on the server: E concurrent edges over loopback, latents/s, p50/p99 latency and bytes per frame, per wire
version and dtype.

The server (``prinet.deploy.server.serve``) runs in its own process with the quick-profile PRI-Net's server part
(untrained: the cost does not depend on the weights); the edges are E DEALER sockets of this process, each
keeping ``--window`` requests in flight, every request a fresh random latent, until ``--requests`` each are
answered or ``--max-seconds`` pass. The baseline, measured in the same run, is one edge with one request in
flight (no batching possible). Bytes per frame are the mean request message size at k = 32 (whole msgpack
message, v1 and v2; it grows with the seq's width, so with ``--requests``). The sigma the server returns
is a stand-in lookup by the ``empty`` flag (a run's calibrated table costs the same order: one gather).

    python bench/serve.py                       # 8 edges x 2000 requests, window 8
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np
import zmq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import print_table, write_results  # noqa: E402


def server_engine():
    import torch

    from prinet.deploy.engine import ServerPart, run_in_blocks
    from prinet.models import build_model
    from prinet.profiles import model_profile
    from prinet.train.targets import TargetSpace

    torch.manual_seed(0)
    model = build_model("prinet", model_profile("quick")).eval()
    part = ServerPart(model, TargetSpace("ray", (0.0, 0.0, 20.0), (5.0, 5.0, 5.0))).eval()

    def block(z, y_img, box, empty):
        with torch.inference_mode():
            return (part(*(torch.from_numpy(a) for a in (z, y_img, box, empty))).numpy(),)

    sigma_m = np.array([[0.1, 0.1, 0.1], [2.0, 2.0, 3.0]], np.float32)  # (points, no points) x axis

    def engine(z, y_img, box, empty):  # the quick profile has no class head: no class probabilities
        (pos,) = run_in_blocks(block, z, y_img, box, empty)
        return pos, sigma_m[empty.astype(np.intp)], None

    return engine, model.latent_dim


def _serve(address: str, ready) -> None:
    import signal

    from prinet.deploy.server import ServeConfig, serve

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    engine, k = server_engine()
    serve(engine, k, ServeConfig(address, log_every_s=3600), lambda: bool(stop), ready=lambda _: ready.set())


def load(
    address: str, edges: int, window: int, requests: int, max_s: float, dtype: str, k: int, version: int
) -> dict:
    """Drive ``edges`` DEALERs; returns latents/s, latency percentiles and the mean request size."""
    from prinet.deploy.codec import SEQ_MODULUS, decode_reply, encode_request

    rng = np.random.default_rng(0)
    ctx = zmq.Context.instance()
    socks = []
    for _ in range(edges):
        s = ctx.socket(zmq.DEALER)
        s.setsockopt(zmq.LINGER, 0)
        s.connect(address)
        socks.append(s)
    poller = zmq.Poller()
    for s in socks:
        poller.register(s, zmq.POLLIN)
    sent = [0] * edges
    done = [0] * edges
    t_sent: list[dict[int, float]] = [{} for _ in range(edges)]  # by wire seq (the reply's)
    latency, sizes = [], []

    def send(i: int) -> None:
        seq = sent[i]
        z = rng.normal(size=k).astype(np.float32)
        empty = version == 2 and seq % 10 == 0
        msg = encode_request(seq, time.time(), z, [1.0, 2.0, 20.0], [0.5, 0.5], dtype, empty, version)
        t_sent[i][seq % SEQ_MODULUS] = time.perf_counter()
        socks[i].send(msg)
        sizes.append(len(msg))
        sent[i] += 1

    t0 = time.perf_counter()
    for i in range(edges):
        for _ in range(min(window, requests)):
            send(i)
    while sum(done) < edges * requests and time.perf_counter() - t0 < max_s:
        for sock, _ in poller.poll(1000):
            i = socks.index(sock)
            while True:
                try:
                    reply = decode_reply(sock.recv(zmq.NOBLOCK))
                except zmq.Again:
                    break
                assert reply.ok and reply.version == version, reply.error
                latency.append(time.perf_counter() - t_sent[i].pop(reply.seq))
                done[i] += 1
                if sent[i] < requests:
                    send(i)
    wall = time.perf_counter() - t0
    for s in socks:
        s.close(linger=0)
    lat = np.asarray(latency) * 1e3
    return {
        "edges": edges,
        "window": window,
        "version": version,
        "dtype": dtype,
        "answered": int(sum(done)),
        "latents_per_s": sum(done) / wall,
        "p50_ms": float(np.percentile(lat, 50)),
        "p99_ms": float(np.percentile(lat, 99)),
        "bytes_per_frame": float(np.mean(sizes)),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--edges", type=int, default=8)
    p.add_argument("--window", type=int, default=8)
    p.add_argument("--requests", type=int, default=2000, help="per edge")
    p.add_argument("--max-seconds", type=float, default=60.0, help="per measurement")
    args = p.parse_args()
    ctx = mp.get_context("spawn")
    probe = zmq.Context.instance().socket(zmq.ROUTER)
    port = probe.bind_to_random_port("tcp://127.0.0.1")
    probe.close()
    address = f"tcp://127.0.0.1:{port}"
    ready = ctx.Event()
    server = ctx.Process(target=_serve, args=(address, ready), daemon=True)
    server.start()
    try:
        if not ready.wait(120):
            raise SystemExit("bench.serve: server did not start in 120 s")
        k = 32
        rows = [
            load(address, 1, 1, min(args.requests, 500), args.max_seconds, "f32", k, 2) | {"case": "baseline"}
        ]
        for version in (1, 2):
            for dtype in ("f32", "f16", "i8"):
                r = load(address, args.edges, args.window, args.requests, args.max_seconds, dtype, k, version)
                rows.append(
                    r
                    | {
                        "case": f"{args.edges} edges",
                        "vs_baseline": r["latents_per_s"] / rows[0]["latents_per_s"],
                    }
                )
    finally:
        server.terminate()
        server.join(10)
    cols = [
        "case",
        "version",
        "dtype",
        "edges",
        "window",
        "answered",
        "latents_per_s",
        "vs_baseline",
        "p50_ms",
        "p99_ms",
        "bytes_per_frame",
    ]
    print_table(rows, cols)
    targets = {"latents_per_s": 5000, "p99_ms": 10.0, "i8_bytes_per_frame": 64}  # the bytes: version 2
    path = write_results("serve", {"rows": rows, "targets": targets, "args": vars(args)})
    print(f"-> {path}")


if __name__ == "__main__":
    main()
