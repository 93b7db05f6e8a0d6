"""The deployment part of ``prinet demo``: export ONNX, serve on loopback, run the edge over the test flights, and
the test-RMSE cost of each payload dtype (f32 / f16 / i8) beside the offline evaluation's RMSE.

The edge (ONNX edge part) encodes every frame once; the f32 pass streams the latents through a server (ONNX
server part) in a thread of this process, and the f16 / i8 passes send the same latents again, so the three
RMSEs differ only by the payload's quantisation.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from prinet.deploy.client import LatentClient
from prinet.deploy.codec import encode_request
from prinet.deploy.edge import run_edge
from prinet.deploy.engine import load_deployment, server_engine
from prinet.deploy.export import export_onnx
from prinet.deploy.pipeline import open_pipeline
from prinet.deploy.server import ServeConfig, serve

DTYPE_ORDER = ("f32", "f16", "i8")


def _rmse(positions: np.ndarray, targets: np.ndarray) -> dict:
    err = positions - targets
    rmse = {a: float(np.sqrt(np.mean(err[:, i] ** 2))) for i, a in enumerate("xyz")}
    return rmse | {"mean": float(np.mean(list(rmse.values())))}


def deploy_step(run: Path, data: Path, onnx_dir: Path, progress: bool = False) -> dict:
    """Export, serve, stream the run's test flights in every dtype; returns bytes/frame and RMSE per dtype."""
    export = export_onnx(load_deployment(run), onnx_dir)
    deployment, pipeline, queries = open_pipeline(run, data, None, "onnx", onnx_dir, "test")
    samples = queries.samples
    stop, ready, bound = threading.Event(), threading.Event(), []
    config = ServeConfig("tcp://127.0.0.1:*", log_every_s=3600)
    server = threading.Thread(
        target=serve,
        args=(server_engine(deployment, "onnx", onnx_dir).locate, deployment.k, config, stop.is_set),
        kwargs={"ready": lambda endpoint: (bound.append(endpoint), ready.set())},
        daemon=True,
    )
    server.start()
    try:
        if not ready.wait(30):
            raise OSError("demo: the loopback server did not start in 30 s")
        if progress:
            from tqdm import tqdm

            samples = tqdm(samples, desc="edge", unit="frame")
        with LatentClient(bound[0]) as client:
            result = run_edge(pipeline, samples, client, "f32")
        dtypes = {
            "f32": {"bytes_per_frame": result.summary["bytes_per_frame"], "rmse_m": result.summary["rmse_m"]}
        }
        targets, frames = result.targets, result.frames  # the same latents again, in the other dtypes
        for dtype in DTYPE_ORDER[1:]:
            with LatentClient(bound[0]) as client:
                for i, f in enumerate(frames):
                    client.submit(i, encode_request(i, f.t, f.z, f.y_img, f.box, dtype))
                client.drain()
                pos = np.asarray([client.replies[i].pos for i in range(len(frames))], np.float64)
                dtypes[dtype] = {
                    "bytes_per_frame": client.bytes_sent / len(frames),
                    "rmse_m": _rmse(pos, targets),
                }
    finally:
        stop.set()
        server.join(10)
    return {"export": export, "edge": result.summary, "dtypes": dtypes}


def dtype_table(deploy: dict, offline_rmse_mean: float) -> str:
    """Printed lines: bytes per frame and test RMSE per dtype, and the edge's f32 RMSE against offline."""
    lines = [f"{'payload':<8s} {'bytes/frame':>11s} {'RMSE mean [m]':>14s} {'vs f32':>9s}"]
    base = deploy["dtypes"]["f32"]["rmse_m"]["mean"]
    for name, d in deploy["dtypes"].items():
        mean = d["rmse_m"]["mean"]
        lines.append(f"{name:<8s} {d['bytes_per_frame']:11.1f} {mean:14.4f} {mean - base:+9.5f}")
    e = deploy["edge"]
    lines.append(
        f"edge over loopback: {e['frames']} frames at {e['frames_per_s']:.1f} frames/s, latency p50 "
        f"{e['latency_p50_ms']:.2f} ms p99 {e['latency_p99_ms']:.2f} ms; f32 RMSE {base:.4f} m vs offline "
        f"`prinet evaluate` {offline_rmse_mean:.4f} m (difference {abs(base - offline_rmse_mean):.1e} m)"
    )
    return "\n".join(lines)
