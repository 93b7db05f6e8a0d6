"""Small hand-made MMAUD-layout folders for the reader tests (the simulator has its own tests)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from prinet.data import files


def write_sequence(
    seq: Path,
    t_image=(),
    t_avia=(),
    t_mid=(),
    t_radar=(),
    t_gt=(),
    image_hw=(6, 8),
    label_1x3=False,
    seed=0,
) -> dict:
    """Write a tiny sequence; returns what was written (arrays by modality and time) for comparison."""
    rng = np.random.default_rng(seed)
    written: dict = {
        "Image": {},
        "livox_avia": {},
        "lidar_360": {},
        "radar_enhance_pcl": {},
        "ground_truth": {},
    }
    for folder in ("Image", "livox_avia", "lidar_360", "radar_enhance_pcl") + (
        ("ground_truth", "class") if t_gt else ()
    ):
        (seq / folder).mkdir(parents=True, exist_ok=True)
    h, w = image_hw
    for t in t_image:
        left = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        right = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        files.write_image_pair(seq / "Image" / f"{t}.png", left, right)
        written["Image"][float(t)] = (left, right)
    for folder, times, n in (
        ("livox_avia", t_avia, 12),
        ("lidar_360", t_mid, 10),
        ("radar_enhance_pcl", t_radar, 0),
    ):
        for t in times:
            if n == 0:
                arr = np.zeros((0,))
            else:
                pts = rng.normal(size=(n, 3))
                arr = np.zeros((n + 5, 3))
                arr[:n] = pts
            files.write_npy(seq / folder / f"{t}.npy", arr)
            written[folder][float(t)] = arr[np.any(arr != 0, axis=1)] if arr.ndim == 2 else np.zeros((0, 3))
    for i, t in enumerate(t_gt):
        label = rng.normal(size=3) * 10
        files.write_npy(
            seq / "ground_truth" / f"{t}.npy", label.reshape(1, 3) if label_1x3 and i % 2 else label
        )
        files.write_npy(seq / "class" / f"{t}.npy", np.array([i % 4]))
        written["ground_truth"][float(t)] = label
    return written


@pytest.fixture
def tiny_root(tmp_path) -> Path:
    """train/seq0001 (labelled, 30/10/20 Hz-like) + train/seq2 + val/seq1 (no labels)."""
    root = tmp_path / "mmaud"
    base = 1706255621.0
    img = [f"{base + 0.033 * k:.6f}".rstrip("0") for k in range(12)]
    avia = [f"{base + 0.004 + 0.1 * k:.6f}".rstrip("0") for k in range(4)]
    gt = [f"{base + 0.01 + 0.05 * k:.6f}".rstrip("0") for k in range(8)]
    write_sequence(root / "train" / "seq0001", img, avia, avia, avia[:2], gt)
    write_sequence(root / "train" / "seq2", img[:6], avia[:2], avia[:2], (), gt[:4], label_1x3=True, seed=1)
    write_sequence(root / "val" / "seq1", img, avia, avia, avia, (), seed=2)
    return root
