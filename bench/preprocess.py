"""Preprocessing throughput (frames/s with 2 workers) at the quick scenario's resolution and at MMAUD's
2560x960, plus where the time goes per stage (one process).

Run: .venv/bin/python bench/preprocess.py [--seconds S]   (simulates its own data under bench/results/tmp)
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import RESULTS, print_table, write_results  # noqa: E402
from prinet.data.mmaud import open_dataset  # noqa: E402
from prinet.data.sim.simulator import load_scenario, simulate  # noqa: E402
from prinet.geometry.se3 import transform_points  # noqa: E402
from prinet.preprocess.build import build_cache  # noqa: E402
from prinet.preprocess.roi import crop_box  # noqa: E402
from prinet.preprocess.sample import SampleProcessor, depth_camera  # noqa: E402
from prinet.preprocess.splat import geometric_tensor  # noqa: E402
from prinet.profiles import cache_profile  # noqa: E402


def stage_times(data: Path, profile: str, n: int = 40) -> dict[str, float]:
    """Mean ms per sample of each stage, on the first ``n`` samples that have a box."""
    ds = open_dataset(data)
    config = cache_profile(profile)
    proc = SampleProcessor(ds.calib, config.sample)
    samples = [s for seq in ds.sequences() for s in seq.samples() if s.has("bbox")][:n]
    acc: dict[str, float] = {}

    def tick(name: str, t0: float) -> float:
        t1 = time.perf_counter()
        acc[name] = acc.get(name, 0.0) + (t1 - t0) * 1e3 / len(samples)
        return t1

    for s in samples:
        t = time.perf_counter()
        raw_l, raw_r = s.load_images()
        t = tick("read+decode PNG", t)
        clouds = [s.load_cloud(m) for m in config.sample.lidars if s.has(m)]
        boxes = s.load_bbox()
        t = tick("read clouds/labels/boxes", t)
        proc.rectifiers["left"].masked_full(raw_l, boxes[0])
        t = tick("masked-full input (box pixels only)", t)
        for side, raw, box in (("left", raw_l, boxes[0]), ("right", raw_r, boxes[1])):
            proc.rectifiers[side].crop(raw, crop_box(box, config.sample.roi), config.sample.roi.crop_hw)
        t = tick("render both crops", t)
        pts = transform_points(proc.rect_from_lidar, np.concatenate(clouds))
        cam_v = depth_camera(proc.rectified, crop_box(boxes[0], config.sample.roi), config.sample.depth_hw)
        geometric_tensor(pts, cam_v, config.sample.geo, full_camera=proc.rectified)
        t = tick("3DPCS geometric tensor", t)
    t = time.perf_counter()
    for s in samples:
        proc.process(s)
    acc["whole process() per sample"] = (time.perf_counter() - t) * 1e3 / len(samples)
    return acc


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=30.0, help="simulated seconds per quick sequence")
    parser.add_argument("--seconds-full", type=float, default=12.0, help="... per full-resolution sequence")
    args = parser.parse_args()
    tmp = RESULTS / "tmp_preprocess"
    shutil.rmtree(tmp, ignore_errors=True)
    rows, stages = [], {}
    runs = (("quick (320x240 per view)", None, args.seconds), ("MMAUD 2560x960", 1.0, args.seconds_full))
    for label, lens_scale, seconds in runs:
        profile = "quick"
        scenario = dataclasses.replace(load_scenario("quick"), duration_s=seconds)
        if lens_scale is not None:
            scenario = dataclasses.replace(
                scenario, rig=dataclasses.replace(scenario.rig, lens_scale=lens_scale)
            )
        data, cache = tmp / f"data_{profile}_{lens_scale}", tmp / f"cache_{profile}_{lens_scale}"
        simulate(scenario, data, sequences=2, seed=0, workers=2)
        t0 = time.perf_counter()
        manifest = build_cache(data, cache, cache_profile(profile), workers=2, progress=False)
        wall = time.perf_counter() - t0
        frames = manifest["counts"]["paired_frames"]
        stages[label] = stage_times(data, profile)
        per_sample_s = stages[label]["whole process() per sample"] / 1e3
        rows.append(
            {
                "data": label,
                "paired_frames": frames,
                "samples": manifest["counts"]["samples"],
                "wall_s": wall,
                "frames_per_s": frames / wall,
                "steady_2_workers_fps": 2 / per_sample_s,
            }
        )
    print_table(rows, ["data", "paired_frames", "samples", "wall_s", "frames_per_s", "steady_2_workers_fps"])
    print(
        "(wall includes starting 2 worker processes and pairing; steady = 2 / per-sample time of one process)"
    )
    for label, acc in stages.items():
        print(f"\nwhere the time goes, {label} (ms per sample, one process):")
        print_table([{"stage": k, "ms": v} for k, v in acc.items()], ["stage", "ms"])
    write_results("preprocess", {"rows": rows, "stages_ms": stages})
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
