"""Real time at the edge: frames/s from image decode to position on full-resolution ``mmaud_like`` frames, and
where the time goes (cProfile cumulative time of each stage's function), for the quick and the paper profile.

One simulated ``mmaud_like`` flight (two 1280 x 960 fisheye views per frame, Livox Avia clouds, simulator
boxes through the truth detector) runs through :class:`prinet.deploy.pipeline.EdgePipeline` (the code of
``prinet edge`` / ``prinet predict``) with an untrained PRI-Net of each profile (the cost does not depend on
the weights), then the server part in process. The baseline, in the same run, is the quick profile without
the model (preprocessing only), and the quick model without the pipeline's read-ahead threads (frames
decoded and preprocessed while the model encodes the previous one). Target: 10 frames/s (the LiDAR rate)
with the quick model.

    python bench/edge.py                      # 1 flight of 3 s, both profiles
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import pstats
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import print_table, write_results  # noqa: E402

#: Stage -> the function whose cumulative time it is (module path fragment, function name).
STAGES = {
    "decode images (PNG)": ("data/files.py", "read_image_pair"),
    "read clouds": ("data/files.py", "read_cloud"),
    "detect (truth boxes)": ("preprocess/detect.py", "detect"),
    "rectify + crop": ("preprocess/rectify.py", "crop"),
    "masked full view": ("preprocess/rectify.py", "masked_full"),
    "3DPCS + geometric tensor": ("preprocess/splat.py", "geometric_tensor"),
}


def deployment_for(profile_name: str, calib):
    """A Deployment of an untrained PRI-Net of ``profile_name`` whose target space fits ``calib``."""
    import torch

    from prinet.deploy.engine import Deployment
    from prinet.models import build_model
    from prinet.profiles import profile
    from prinet.train.checkpoint import LoadedModel
    from prinet.train.targets import TargetSpace

    torch.manual_seed(0)
    prof = profile(profile_name)
    cfg = dataclasses.replace(prof.model, pretrained=None)
    model = build_model("prinet", cfg).eval()
    rect = calib.left.rectified
    space = TargetSpace(
        "ray",
        (0.0, 0.0, 20.0),
        (10.0, 10.0, 10.0),
        tuple(np.asarray(calib.left.rect_from_lidar, np.float64).ravel()),
        (rect.fx, rect.fy, rect.cx, rect.cy, float(rect.width), float(rect.height)),
    )
    return Deployment(Path("."), LoadedModel(model, "prinet", cfg, space, None), prof.cache)


class NoModel:
    """The baseline's edge part: preprocessing only."""

    def __call__(self, batch):
        n = batch.bbox.shape[0]
        return np.zeros((n, 32), np.float32), np.zeros((n, 3), np.float32)


def measure(name: str, deployment, ds, samples, with_model: bool, read_ahead: int = 2) -> dict:
    from prinet.deploy.engine import TorchEdge, TorchServer
    from prinet.deploy.pipeline import EdgePipeline

    encoder = TorchEdge(deployment) if with_model else NoModel()
    pipeline = EdgePipeline(deployment, ds.calib, encoder, read_ahead)
    server = TorchServer(deployment) if with_model else None
    pipeline(samples[0])  # warm-up (first-call allocations, thread pools)
    pipeline.seconds.clear()
    t0 = time.perf_counter()
    frames = 0
    for frame in pipeline.frames(samples[1:]):
        t1 = time.perf_counter()
        if server is not None:
            server(frame.z[None], frame.y_img[None], frame.box[None])
        pipeline.seconds["regress"] += time.perf_counter() - t1
        frames += 1
    wall = time.perf_counter() - t0
    n = max(frames, 1)
    row = {"case": name, "frames": frames, "frames_per_s": frames / wall, "ms_per_frame": 1e3 * wall / n}
    row |= {f"{k} [ms]": 1e3 * v / n for k, v in pipeline.seconds.items()}
    if not with_model:  # the preprocessing's parts, from a profiled second pass (cProfile slows torch a lot)
        pipeline.read_ahead = 0  # cProfile sees the calling thread only
        profiler = cProfile.Profile()
        profiler.runcall(lambda: list(pipeline.frames(samples[1:])))
        stats = pstats.Stats(profiler).stats
        for stage, (path, func) in STAGES.items():
            cum = sum(v[3] for (f, _, fn), v in stats.items() if fn == func and f.endswith(path))
            row[stage] = 1e3 * cum / n
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=3.0, help="seconds of simulated flight")
    p.add_argument("--threads", type=int, default=1, help="torch threads (prinet edge's default)")
    args = p.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    from prinet.data.mmaud import open_dataset
    from prinet.data.sim.simulator import load_scenario, simulate

    with tempfile.TemporaryDirectory(prefix="bench-edge-") as tmp:
        scenario = dataclasses.replace(load_scenario("mmaud_like"), duration_s=args.duration)
        simulate(scenario, Path(tmp), sequences=1, seed=0)
        ds = open_dataset(tmp)
        quick = deployment_for("quick", ds.calib)
        samples = [s for seq in ds.sequences() for s in seq.samples(config=quick.cache_config.pairing)]
        rows = [measure("baseline: quick preprocessing only", quick, ds, samples, False)]
        rows.append(measure("quick model, no read-ahead", quick, ds, samples, True, read_ahead=0))
        rows.append(measure("quick model", quick, ds, samples, True))
        rows.append(measure("paper model (Table I)", deployment_for("paper", ds.calib), ds, samples, True))
    for r in rows[1:]:
        r["vs_baseline"] = r["frames_per_s"] / rows[0]["frames_per_s"]
    walls = ["preprocess [ms]", "encode [ms]", "regress [ms]"]
    print_table(rows, ["case", "frames", "frames_per_s", "vs_baseline", "ms_per_frame", *walls])
    print("\nwhere the preprocessing time goes [ms per frame, cProfile]")
    print_table(rows[:1], ["case", *STAGES])
    path = write_results("edge", {"rows": rows, "target_frames_per_s": 10, "args": vars(args)})
    print(f"-> {path}")


if __name__ == "__main__":
    main()
