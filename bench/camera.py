"""Mei projection throughput: MeiCamera.project vs cv2.omnidir.projectPoints on the same 1 M points (float64).

Run: .venv/bin/python bench/camera.py [--points N]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.timing import print_table, time_interleaved, write_results  # noqa: E402
from prinet.geometry.camera import MeiCamera, PinholeCamera  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--points", type=int, default=1_000_000)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(args.points, 3))
    pts[:, 2] = np.abs(pts[:, 2]) + 0.2
    rows = []
    for name, cam in [("mmaud_left", MeiCamera.mmaud_left()), ("mmaud_right", MeiCamera.mmaud_right())]:
        zeros = np.zeros(3)
        pts_cv = pts.reshape(-1, 1, 3)
        uv, valid = cam.project(pts)
        ref, _ = cv2.omnidir.projectPoints(pts_cv, zeros, zeros, cam.K, cam.xi, cam.D)
        max_diff = float(np.abs(uv - ref.reshape(-1, 2))[valid].max())
        t = time_interleaved(
            {
                "prinet": lambda cam=cam: cam.project(pts),
                "opencv": lambda cam=cam, p=pts_cv, z=zeros: cv2.omnidir.projectPoints(
                    p, z, z, cam.K, cam.xi, cam.D
                ),
            },
            min_time_s=2.0,
        )
        rows.append(
            {
                "camera": name,
                "points": args.points,
                "prinet_ms": t["prinet"] * 1e3,
                "opencv_ms": t["opencv"] * 1e3,
                "prinet_Mpts_s": args.points / t["prinet"] / 1e6,
                "opencv_Mpts_s": args.points / t["opencv"] / 1e6,
                "x_vs_opencv": t["opencv"] / t["prinet"],
                "max_diff_px": max_diff,
            }
        )
    target = PinholeCamera.from_fov(120.0, 1280, 960)
    t_maps = time_interleaved(
        {"rectify_maps": lambda: MeiCamera.mmaud_left().rectify_maps(target)}, min_time_s=1.0
    )
    print_table(
        rows,
        [
            "camera",
            "points",
            "prinet_ms",
            "opencv_ms",
            "prinet_Mpts_s",
            "opencv_Mpts_s",
            "x_vs_opencv",
            "max_diff_px",
        ],
    )
    print(f"rectify_maps 1280x960: {t_maps['rectify_maps'] * 1e3:.1f} ms (once per camera)")
    write_results("camera", {"rows": rows, "rectify_maps_1280x960_ms": t_maps["rectify_maps"] * 1e3})


if __name__ == "__main__":
    main()
