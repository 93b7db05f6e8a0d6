"""prinet.geometry: 4x4 poses (``a_from_b``), the Mei and pinhole camera models, LiDAR geometry and scan patterns.

Pure numpy; every other floor of the package builds on it. See docs/conventions.md for frames and pixels.
"""

from prinet.geometry.camera import MMAUD_PRESETS, MeiCamera, PinholeCamera, crop_affine
from prinet.geometry.lidar import (
    SCAN_PATTERNS,
    SPEED_OF_LIGHT,
    LivoxAvia,
    LivoxMid360,
    ScanPattern,
    SpinningLidar,
    cartesian_to_spherical,
    range_from_tof,
    spherical_to_cartesian,
    tof_from_range,
)
from prinet.geometry.se3 import (
    check_pose,
    compose,
    invert,
    pose_from_euler,
    pose_from_matrix,
    pose_from_quat,
    pose_from_rotvec,
    transform_points,
)

__all__ = [
    "MMAUD_PRESETS",
    "SCAN_PATTERNS",
    "SPEED_OF_LIGHT",
    "LivoxAvia",
    "LivoxMid360",
    "MeiCamera",
    "PinholeCamera",
    "ScanPattern",
    "SpinningLidar",
    "cartesian_to_spherical",
    "check_pose",
    "compose",
    "crop_affine",
    "invert",
    "pose_from_euler",
    "pose_from_matrix",
    "pose_from_quat",
    "pose_from_rotvec",
    "range_from_tof",
    "spherical_to_cartesian",
    "tof_from_range",
    "transform_points",
]
