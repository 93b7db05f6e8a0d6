"""3DPCS speed: prinet's splat_depth vs a whole-image np.minimum.at + erosion version vs the reference loop.

A 24 000-point Livox Avia frame (rosette directions, ranges 5-80 m, boresight on the camera axis) is splatted
onto the full 1280x960 rectified view and onto a 224x224 ROI, for R in {0, 1, 2, 3, 5}; plus a worst case with
the points spread uniformly over the whole image. Run: .venv/bin/python bench/splat.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for tests.reference

from bench.timing import print_table, time_call, time_interleaved, write_results  # noqa: E402
from prinet.geometry import se3  # noqa: E402
from prinet.geometry.camera import PinholeCamera  # noqa: E402
from prinet.geometry.lidar import LivoxAvia  # noqa: E402
from prinet.preprocess.splat import splat_depth  # noqa: E402
from tests.reference.splat_loop import splat_loop  # noqa: E402


def splat_plain(pts: np.ndarray, cam: PinholeCamera, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """The obvious vectorised version: whole-image z-buffer with np.minimum.at, erosion, inf -> 0."""
    z = pts[:, 2]
    ok = np.isfinite(pts).all(1) & (z > 0)
    u = cam.fx * pts[ok, 0] / z[ok] + cam.cx
    v = cam.fy * pts[ok, 1] / z[ok] + cam.cy
    inside = (u >= -0.5) & (u < cam.width - 0.5) & (v >= -0.5) & (v < cam.height - 0.5)
    col = np.floor(u[inside] + 0.5).astype(np.int64)
    row = np.floor(v[inside] + 0.5).astype(np.int64)
    zbuf = np.full((cam.height, cam.width), np.inf, np.float32)
    np.minimum.at(zbuf.reshape(-1), row * cam.width + col, z[ok][inside].astype(np.float32))
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    depth = cv2.erode(zbuf, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=float(np.inf))
    depth[np.isinf(depth)] = 0
    return depth, depth > 0


def avia_frame(cam_from_avia: np.ndarray, seed: int = 0) -> np.ndarray:
    dirs = LivoxAvia(seed=seed).directions(0)
    ranges = np.random.default_rng(seed).uniform(5, 80, size=(len(dirs), 1))
    return se3.transform_points(cam_from_avia, dirs * ranges)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer radii, reference loop at R=3 only")
    args = parser.parse_args()
    full = PinholeCamera.from_fov(120.0, 1280, 960)
    roi = full.crop_scale([600.0, 420.0, 680.0, 500.0], (224, 224))
    # Avia boresight (+x) onto the camera's optical axis (+z): cam_from_avia maps x->z, y->-x, z->-y
    cam_from_avia = se3.pose_from_matrix([[0, -1, 0], [0, 0, -1], [1, 0, 0]])
    rng = np.random.default_rng(1)
    uniform = full.unproject(rng.uniform([0, 0], [1280, 960], (24000, 2)), rng.uniform(5, 80, 24000))
    scenes = {
        "avia->1280x960": (avia_frame(cam_from_avia), full),
        "avia->roi224": (avia_frame(cam_from_avia), roi),
        "uniform->1280x960": (uniform, full),
    }
    radii = [3] if args.quick else [0, 1, 2, 3, 5]
    rows = []
    for scene, (pts, cam) in scenes.items():
        for radius in radii:
            out = splat_depth(pts, cam, radius)
            depth_plain, _ = splat_plain(pts, cam, radius)
            assert np.array_equal(out.depth, depth_plain), "plain version disagrees"
            t = time_interleaved(
                {
                    "prinet": lambda pts=pts, cam=cam, r=radius: splat_depth(pts, cam, r),
                    "plain": lambda pts=pts, cam=cam, r=radius: splat_plain(pts, cam, r),
                }
            )
            t_fast, t_plain = t["prinet"], t["plain"]
            row = {
                "scene": scene,
                "R": radius,
                "points_in_view": out.n_kept,
                "prinet_ms": t_fast * 1e3,
                "plain_ms": t_plain * 1e3,
                "x_vs_plain": t_plain / t_fast,
            }
            if radius == 3 or not args.quick:
                t_ref = time_call(
                    lambda pts=pts, cam=cam, r=radius: splat_loop(
                        pts, cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, r
                    ),
                    min_time_s=0.0,
                    max_calls=1,
                )
                row.update(reference_ms=t_ref * 1e3, x_vs_reference=t_ref / t_fast)
            rows.append(row)
            print(f"  {scene} R={radius}: {t_fast * 1e3:.3f} ms", file=sys.stderr)
    print_table(
        rows,
        [
            "scene",
            "R",
            "points_in_view",
            "prinet_ms",
            "plain_ms",
            "x_vs_plain",
            "reference_ms",
            "x_vs_reference",
        ],
    )
    write_results("splat", {"points": 24000, "rows": rows})


if __name__ == "__main__":
    main()
