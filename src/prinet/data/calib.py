"""``calib.yaml``: the calibration a dataset root carries (prinet's file; MMAUD publishes no such file).

```yaml
format: prinet-calib-1
note: ...                          # where the numbers come from
image_size: {height: 960, width: 1280}   # one view; the PNG is height x 2*width (left = first half)
cameras:
  left:                            # MeiCamera.to_dict() plus the two entries below
    model: mei
    xi: 2.94142475 ... width: 1280, height: 960
    cam_from_lidar: [[...], [...], [...], [...]]   # 4x4: p_cam = cam_from_lidar @ p_lidar
    rectified: {fx, fy, cx, cy, width, height, rect_from_cam: 4x4}   # the pinhole view boxes live in
  right: {...}
lidars:                            # cloud folders; clouds are stored in the LiDAR/world frame L
  livox_avia: {lidar_from_sensor: 4x4}   # mounting of the sensor in L (informative)
  lidar_360: {lidar_from_sensor: 4x4}
radar: radar_enhance_pcl           # or null
```
The intrinsics are MMAUD's published Kalibr values; **no official camera-LiDAR extrinsics exist**, so
``cam_from_lidar`` is always a configuration value (the simulator's, or the user's own estimate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from prinet.config import yaml_problem
from prinet.data.files import write_text
from prinet.geometry.camera import MeiCamera, PinholeCamera
from prinet.geometry.se3 import check_pose, invert, pose_from_matrix, pose_from_rotvec
from prinet.storage import check_format

FORMAT = "prinet-calib-1"
#: Default horizontal field of view of the rectified (pinhole) views.
RECTIFIED_FOV_DEG = 120.0
#: Nominal stereo baseline of MMAUD's rig (MMAUD.md), metres.
MMAUD_BASELINE_M = 0.178


@dataclass(frozen=True)
class CameraCalib:
    """One camera: its Mei lens, its pose relative to L, and its rectified pinhole view.

    Shapes: cam_from_lidar (4, 4), rect_from_cam (4, 4).
    """

    camera: MeiCamera
    cam_from_lidar: np.ndarray
    rectified: PinholeCamera
    rect_from_cam: np.ndarray = field(default_factory=lambda: np.eye(4))

    @property
    def rect_from_lidar(self) -> np.ndarray:
        """Pose of L in the rectified frame. Shapes: (4, 4)."""
        return self.rect_from_cam @ self.cam_from_lidar


@dataclass(frozen=True)
class Calib:
    """Both cameras, the image size of one view, and the LiDARs (name -> ``lidar_from_sensor`` mounting)."""

    left: CameraCalib
    right: CameraCalib
    lidars: dict[str, np.ndarray]
    radar: str | None = "radar_enhance_pcl"
    note: str = ""

    @property
    def image_size(self) -> tuple[int, int]:
        """(height, width) of one view."""
        return (self.left.camera.height, self.left.camera.width)

    @property
    def lidar_names(self) -> tuple[str, ...]:
        return tuple(self.lidars)

    def camera(self, side: str) -> CameraCalib:
        if side not in ("left", "right"):
            raise ValueError(f"camera side: expected 'left' or 'right', found {side!r}")
        return self.left if side == "left" else self.right


def avia_up_mounting(translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``lidar_from_avia`` for an Avia looking at the zenith: its boresight +x becomes L's +z.

    The sensor's y stays L's y, so its z points to L's -x. Shapes: -> (4, 4).
    """
    rot = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    return pose_from_matrix(rot, translation)


def default_rectified(camera: MeiCamera, fov_deg: float = RECTIFIED_FOV_DEG) -> PinholeCamera:
    """The default rectified view: same size and centre of projection, ``fov_deg`` horizontal FoV."""
    return PinholeCamera.from_fov(fov_deg, camera.width, camera.height)


def default_calib(scale: float = 1.0, baseline_m: float = MMAUD_BASELINE_M) -> Calib:
    """MMAUD's intrinsics (optionally ``scale``-d) with nominal, **unofficial** extrinsics.

    Both cameras look up with their axes parallel to L (x east, y north, z = optical axis = zenith); the
    left one sits 0.2 m north and 0.1 m below the Avia, half a baseline to the west, the right one half a
    baseline to the east (so disparity u_left - u_right is positive). The Avia looks up at L's origin; the
    Mid-360 stands upright 0.15 m below it.
    """
    cams = {"left": MeiCamera.mmaud_left(), "right": MeiCamera.mmaud_right()}
    out = {}
    for side, sign in (("left", -1.0), ("right", 1.0)):
        cam = cams[side] if scale == 1.0 else cams[side].scaled(scale)
        lidar_from_cam = pose_from_rotvec((0.0, 0.0, 0.0), (sign * baseline_m / 2, 0.2, -0.1))
        out[side] = CameraCalib(cam, invert(lidar_from_cam), default_rectified(cam))
    lidars = {"livox_avia": avia_up_mounting(), "lidar_360": pose_from_rotvec((0, 0, 0), (0.0, 0.0, -0.15))}
    note = "MMAUD intrinsics (Kalibr omni-radtan); extrinsics are nominal, NOT official (none are published)"
    return Calib(out["left"], out["right"], lidars, "radar_enhance_pcl", note)


def _matrix(value, where: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64) if isinstance(value, list) else None
    if arr is None or arr.shape != (4, 4):
        raise ValueError(f"{where}: expected a 4x4 list of lists, found {value!r}")
    return check_pose(arr, where)


def _camera_from_dict(data, where: str) -> CameraCalib:
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping, found {type(data).__name__}")
    data = dict(data)
    for key in ("cam_from_lidar", "rectified"):
        if key not in data:
            raise ValueError(f"{where}: missing key {key!r}")
    cam_from_lidar = _matrix(data.pop("cam_from_lidar"), f"{where}.cam_from_lidar")
    rect = data.pop("rectified")
    if not isinstance(rect, dict) or "rect_from_cam" not in rect:
        raise ValueError(
            f"{where}.rectified: expected a mapping with pinhole fx, fy, cx, cy, width, height, rect_from_cam"
        )
    rect = dict(rect)
    rect_from_cam = _matrix(rect.pop("rect_from_cam"), f"{where}.rectified.rect_from_cam")
    return CameraCalib(
        MeiCamera.from_dict(data, where),
        cam_from_lidar,
        PinholeCamera.from_dict(rect, f"{where}.rectified"),
        rect_from_cam,
    )


def calib_from_dict(data, source: str = "calib") -> Calib:
    """Build a :class:`Calib` from the parsed YAML mapping, strictly (unknown keys are errors)."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a mapping, found {type(data).__name__}")
    known = {"format", "note", "image_size", "cameras", "lidars", "radar"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"{source}: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")
    check_format(data, FORMAT, None, source)  # the version is part of the format name
    cams = data.get("cameras")
    if not isinstance(cams, dict) or set(cams) != {"left", "right"}:
        raise ValueError(f"{source}: cameras: expected entries 'left' and 'right', found {cams!r:.80}")
    left = _camera_from_dict(cams["left"], f"{source}: cameras.left")
    right = _camera_from_dict(cams["right"], f"{source}: cameras.right")
    if (left.camera.height, left.camera.width) != (right.camera.height, right.camera.width):
        raise ValueError(f"{source}: left and right cameras differ in size")
    size = data.get("image_size")
    if size is not None and size != {"height": left.camera.height, "width": left.camera.width}:
        raise ValueError(
            f"{source}: image_size {size} does not match the cameras' {left.camera.width}x{left.camera.height}"
        )
    lidars_raw = data.get("lidars") or {}
    if not isinstance(lidars_raw, dict):
        raise ValueError(f"{source}: lidars: expected a mapping of name -> {{lidar_from_sensor}}")
    lidars = {}
    for name, entry in lidars_raw.items():
        if not isinstance(entry, dict) or set(entry) != {"lidar_from_sensor"}:
            raise ValueError(f"{source}: lidars.{name}: expected exactly {{lidar_from_sensor: 4x4}}")
        lidars[str(name)] = _matrix(entry["lidar_from_sensor"], f"{source}: lidars.{name}.lidar_from_sensor")
    radar = data.get("radar")
    if radar is not None and not isinstance(radar, str):
        raise ValueError(f"{source}: radar: expected a folder name or null, found {radar!r}")
    return Calib(left, right, lidars, radar, str(data.get("note", "")))


def calib_to_dict(calib: Calib) -> dict:
    """The YAML-ready mapping of a :class:`Calib` (inverse of :func:`calib_from_dict`)."""

    def pose(m: np.ndarray) -> list:
        return [[float(v) for v in row] for row in np.asarray(m)]

    cams = {}
    for side in ("left", "right"):
        c = calib.camera(side)
        rect = {k: v for k, v in c.rectified.to_dict().items() if k != "model"}
        cams[side] = {
            **c.camera.to_dict(),
            "cam_from_lidar": pose(c.cam_from_lidar),
            "rectified": {**rect, "rect_from_cam": pose(c.rect_from_cam)},
        }
    h, w = calib.image_size
    return {
        "format": FORMAT,
        "note": calib.note,
        "image_size": {"height": h, "width": w},
        "cameras": cams,
        "lidars": {name: {"lidar_from_sensor": pose(m)} for name, m in calib.lidars.items()},
        "radar": calib.radar,
    }


def read_calib(path: str | Path) -> Calib:
    """Read ``calib.yaml``; any problem is a ValueError naming the file and the key."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f"{path}: cannot read calibration ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text (YAML) file") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({yaml_problem(exc)})") from None
    return calib_from_dict(data, str(path))


class _Dumper(yaml.SafeDumper):
    """Writes lists of numbers (matrix rows) on one line."""


def _represent_list(dumper: yaml.SafeDumper, data: list):
    flow = all(isinstance(v, (int, float)) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def write_calib(path: str | Path, calib: Calib) -> None:
    """Write ``calib.yaml`` atomically; floats keep full precision (``read_calib`` gives them back exactly)."""
    text = yaml.dump(calib_to_dict(calib), Dumper=_Dumper, sort_keys=False, width=120)
    write_text(path, text)


def stereo_baseline_m(calib: Calib) -> float:
    """Distance between the two camera centres (m)."""
    c_left = invert(calib.left.cam_from_lidar)[:3, 3]
    c_right = invert(calib.right.cam_from_lidar)[:3, 3]
    return float(math.dist(c_left, c_right))
