"""Slow, obviously correct 3DPCS (eqs. (7)-(8)): plain Python loops, one point and one pixel at a time."""

import math

import numpy as np


def splat_loop(points_cam, fx, fy, cx, cy, width, height, radius):
    """Returns (depth (H, W) float32, sparse (H, W) float32, dropped dict), 0 = no point."""
    sparse = {}
    dropped = {"non_finite": 0, "behind_camera": 0, "outside_image": 0}
    for x, y, z in np.asarray(points_cam, dtype=np.float64).tolist():
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            dropped["non_finite"] += 1
            continue
        if z <= 0:
            dropped["behind_camera"] += 1
            continue
        u = fx * x / z + cx  # eq. (7)
        v = fy * y / z + cy
        if not (-0.5 <= u < width - 0.5 and -0.5 <= v < height - 0.5):
            dropped["outside_image"] += 1
            continue
        col, row = math.floor(u + 0.5), math.floor(v + 0.5)  # nearest pixel centre
        d = float(np.float32(z))
        sparse[(row, col)] = min(sparse.get((row, col), math.inf), d)
    depth = np.zeros((height, width), np.float32)
    sparse_img = np.zeros((height, width), np.float32)
    for (row, col), d in sparse.items():
        sparse_img[row, col] = d
    # eq. (8): every pixel within L-inf distance R of a hit pixel takes the minimum depth.
    for (row, col), d in sparse.items():
        for r in range(row - radius, row + radius + 1):
            for c in range(col - radius, col + radius + 1):
                if 0 <= r < height and 0 <= c < width and (depth[r, c] == 0 or d < depth[r, c]):
                    depth[r, c] = d
    return depth, sparse_img, dropped
