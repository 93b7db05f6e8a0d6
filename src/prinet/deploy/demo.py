"""The deployment part of ``prinet demo``: export ONNX, serve on loopback, run the edge over the test flights, and
the test-RMSE cost of each payload dtype (f32 / f16 / i8) beside the offline evaluation's RMSE.

The edge (ONNX edge part) encodes every frame once; the f32 pass streams the latents through a server (ONNX
server part) in a thread of this process, and the f16 / i8 passes send the same latents again, so the three
RMSEs differ only by the payload's quantisation. Then the answers at every labelled instant of the test flights,
scored as the challenge does (:mod:`prinet.score`): the frames alone (an unanswered label takes the nearest
answer), the edge's online track, and the offline track of ``prinet predict``, with one flight's plot.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from prinet.deploy.client import LatentClient
from prinet.deploy.codec import encode_request
from prinet.deploy.edge import per_axis_rmse, run_edge
from prinet.deploy.engine import load_deployment, server_engine
from prinet.deploy.export import export_onnx
from prinet.deploy.pipeline import open_pipeline
from prinet.deploy.server import ServeConfig, serve

DTYPE_ORDER = ("f32", "f16", "i8")


TRACKS = (
    ("per-frame (nearest)", "none"),
    ("online track (edge)", "causal"),
    ("offline track (predict)", "smooth"),
)


def deploy_step(run: Path, data: Path, onnx_dir: Path, progress: bool = False, plot=None) -> dict:
    """Export, serve, stream the run's test flights in every dtype; returns bytes/frame and RMSE per dtype, and
    the scores over every labelled instant per answer (``plot``: where to draw the first test flight)."""
    export = export_onnx(load_deployment(run), onnx_dir)
    deployment, pipeline, queries = open_pipeline(run, data, None, "onnx", onnx_dir, "test")
    samples = queries.samples
    stop, ready, bound = threading.Event(), threading.Event(), []
    config = ServeConfig("tcp://127.0.0.1:*", log_every_s=3600)
    server = threading.Thread(
        target=serve,
        args=(server_engine(deployment, "onnx", onnx_dir).locate, deployment.k, config, stop.is_set),
        kwargs={
            "ready": lambda endpoint: (bound.append(endpoint), ready.set()),
            "classes": deployment.classes,
        },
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
                    client.submit(i, encode_request(i, f.t, f.z, f.y_img, f.box, dtype, empty=f.empty))
                client.drain()
                pos = np.asarray([client.replies[i].pos for i in range(len(frames))], np.float64)
                dtypes[dtype] = {
                    "bytes_per_frame": client.bytes_sent / len(frames),
                    "rmse_m": per_axis_rmse(pos - targets),
                }
    finally:
        stop.set()
        server.join(10)
    return {
        "export": export,
        "edge": result.summary,
        "dtypes": dtypes,
        "every_label": track_step(result, queries, deployment, data, plot),
    }


def track_step(result, queries, deployment, data: Path, plot=None) -> dict:
    """Scores over every labelled instant of the test flights of the frames alone and of both tracks."""
    from prinet.data.mmaud import open_dataset
    from prinet.deploy.client_answers import client_cues, track_answers
    from prinet.score import labels_of_dataset, score_results
    from prinet.score_plots import plot_flight

    labels = labels_of_dataset(open_dataset(data), list(queries.times))
    out = {}
    cues = client_cues(result, deployment)
    for name, mode in TRACKS:
        answers = track_answers(result, queries, deployment, cues, mode)
        score = score_results(answers.rows(), labels, answers)
        out[name] = {k: score[k] for k in ("labels", "answered", "coverage", "all_labels", "by_gap_s")}
        out[name]["sources"] = answers.counts()
        if mode == "smooth" and plot is not None:
            name, lab = max(labels.items(), key=lambda item: len(item[1].t))
            plot_flight(name, answers.rows(), lab, answers, plot)
    return out


def track_table(every: dict) -> str:
    """Printed lines: coverage and RMSE over every labelled instant for the frames alone and the two tracks."""
    first = next(iter(every.values()))
    lines = [
        f"every labelled instant of the test flights ({first['labels']} labels):",
        f"{'answer':<24s} {'answered':>9s} {'x':>7s} {'y':>7s} {'z':>7s} {'mean':>7s}  by gap to a frame [m]",
    ]
    for name, e in every.items():
        m = e["all_labels"]
        gaps = " ".join(f"{b['rmse_mean_m']:.2f}" if b["count"] else "-" for b in e["by_gap_s"] or [])
        lines.append(
            f"{name:<24s} {100 * e['coverage']:8.1f}% "
            + " ".join(f"{m['rmse_m'][a]:7.3f}" for a in "xyz")
            + f" {m['rmse_mean_m']:7.3f}  {gaps}"
        )
    lines.append(
        "(gap bins 0-0.5, 0.5-1, 1-3, 3+ s; per-frame: an unanswered label takes the nearest answer)"
    )
    return "\n".join(lines)


def dtype_table(deploy: dict, offline_rmse_mean: float) -> str:
    """Printed lines: bytes per frame and test RMSE per dtype (the server's answers), and the edge's f32 RMSE on
    the frames with a LiDAR point against the offline evaluation's on the same samples, ``offline_rmse_mean``
    (the frames without one its client answers by their flight's box line, :mod:`prinet.train.typed_box`, in the
    tracks and in ``prinet evaluate``, not the server)."""
    lines = [f"{'payload':<8s} {'bytes/frame':>11s} {'RMSE mean [m]':>14s} {'vs f32':>9s}"]
    base = deploy["dtypes"]["f32"]["rmse_m"]["mean"]
    for name, d in deploy["dtypes"].items():
        mean = d["rmse_m"]["mean"]
        lines.append(f"{name:<8s} {d['bytes_per_frame']:11.1f} {mean:14.4f} {mean - base:+9.5f}")
    e = deploy["edge"]
    seen = (e.get("rmse_parts_m") or {}).get("with_points") or e["rmse_m"]
    lines.append(
        f"edge over loopback: {e['frames']} frames at {e['frames_per_s']:.1f} frames/s, latency p50 "
        f"{e['latency_p50_ms']:.2f} ms p99 {e['latency_p99_ms']:.2f} ms; f32 RMSE on the frames with a point "
        f"{seen['mean']:.4f} m vs offline `prinet evaluate` {offline_rmse_mean:.4f} m (difference "
        f"{abs(seen['mean'] - offline_rmse_mean):.1e} m)"
    )
    return "\n".join(lines)
