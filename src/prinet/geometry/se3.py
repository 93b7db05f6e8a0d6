"""Rigid poses as 4x4 homogeneous arrays named ``a_from_b`` (so ``p_a = a_from_b @ p_b``).

In a product the inner names cancel: ``cam_from_world = cam_from_lidar @ lidar_from_world``.
Rotations are built with :class:`scipy.spatial.transform.Rotation`; nothing here hand-rolls them.
All functions take and return float64 NumPy arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

_ORTHO_TOL = 1e-6
_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_EYE3 = np.eye(3)


def _vector(x: ArrayLike, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), found {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: values must be finite, found {a.tolist()}")
    return a


def check_pose(a_from_b: ArrayLike, name: str = "pose") -> np.ndarray:
    """Validate a 4x4 rigid pose (finite, orthonormal rotation with det +1, last row 0 0 0 1).

    Shapes: (4, 4) -> (4, 4) float64.
    """
    pose = np.asarray(a_from_b, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"{name}: expected a (4, 4) pose, found shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise ValueError(f"{name}: pose has non-finite entries")
    if np.abs(pose[3] - _LAST_ROW).max() > _ORTHO_TOL:
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1], found {pose[3].tolist()}")
    rot = pose[:3, :3]
    # plain max-abs checks: np.allclose costs ~20x more, and poses are checked on every hot call
    if np.abs(rot @ rot.T - _EYE3).max() > _ORTHO_TOL or np.linalg.det(rot) <= 0:
        raise ValueError(f"{name}: upper-left 3x3 block is not a rotation (orthonormal, det +1)")
    return pose


def pose_from_matrix(rotation: ArrayLike, translation: ArrayLike = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Pose from a 3x3 rotation matrix and a translation (metres).

    Shapes: rotation (3, 3), translation (3,) -> (4, 4).
    """
    rot = np.asarray(rotation, dtype=np.float64)
    if rot.shape != (3, 3):
        raise ValueError(f"rotation: expected shape (3, 3), found {rot.shape}")
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = _vector(translation, 3, "translation")
    return check_pose(pose, "rotation")


def pose_from_rotvec(rotvec: ArrayLike, translation: ArrayLike = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Pose from a rotation vector (axis * angle, radians) and a translation.

    Shapes: rotvec (3,), translation (3,) -> (4, 4).
    """
    rot = Rotation.from_rotvec(_vector(rotvec, 3, "rotvec")).as_matrix()
    return pose_from_matrix(rot, translation)


def pose_from_quat(quat_xyzw: ArrayLike, translation: ArrayLike = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Pose from a unit quaternion in scalar-last order (x, y, z, w), as ROS and SciPy write it.

    Shapes: quat_xyzw (4,), translation (3,) -> (4, 4).
    """
    q = _vector(quat_xyzw, 4, "quat_xyzw")
    norm = np.linalg.norm(q)
    if abs(norm - 1.0) > 1e-6:
        raise ValueError(f"quat_xyzw: expected a unit quaternion, found norm {norm:.6g}")
    return pose_from_matrix(Rotation.from_quat(q).as_matrix(), translation)


def pose_from_euler(seq: str, angles_rad: ArrayLike, translation: ArrayLike = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Pose from Euler angles in SciPy's convention (``"xyz"`` extrinsic, ``"XYZ"`` intrinsic), radians."""
    rot = Rotation.from_euler(seq, _vector(angles_rad, len(seq), "angles_rad")).as_matrix()
    return pose_from_matrix(rot, translation)


def compose(a_from_b: ArrayLike, b_from_c: ArrayLike) -> np.ndarray:
    """``a_from_c = a_from_b @ b_from_c``. Shapes: (4, 4), (4, 4) -> (4, 4)."""
    return check_pose(a_from_b, "a_from_b") @ check_pose(b_from_c, "b_from_c")


def invert(a_from_b: ArrayLike) -> np.ndarray:
    """``b_from_a``, using the rigid structure (R^T, -R^T t), not a general matrix inverse.

    Shapes: (4, 4) -> (4, 4).
    """
    pose = check_pose(a_from_b, "a_from_b")
    rot_t = pose[:3, :3].T
    out = np.eye(4)
    out[:3, :3] = rot_t
    out[:3, 3] = -rot_t @ pose[:3, 3]
    return out


def transform_points(a_from_b: ArrayLike, pts_b: ArrayLike) -> np.ndarray:
    """Map points from frame b to frame a.

    Shapes: a_from_b (4, 4), pts_b (N, 3) -> pts_a (N, 3) float64. Non-finite points stay non-finite
    (callers that must drop them, such as splatting, count them).
    """
    pose = check_pose(a_from_b, "a_from_b")
    pts = np.asarray(pts_b, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"pts_b: expected shape (N, 3), found {pts.shape}")
    with np.errstate(invalid="ignore", over="ignore"):  # inf * 0 in a row is NaN: that row stays non-finite
        return pts @ pose[:3, :3].T + pose[:3, 3]
