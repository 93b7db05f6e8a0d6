"""Reading and writing single MMAUD files: side-by-side PNG pairs, point clouds, labels, classes, boxes.

Readers validate what they read and raise :class:`DataFileError` (a ``ValueError``) naming the file, the
expected and the found shape; they never return half-understood data. Writers are atomic: the bytes go to a
hidden temporary file in the target folder which is then renamed over the target, so a crash never leaves a
half-written file under a real name (the reader ignores hidden files).

Timestamps are ROS times in seconds written as decimal text (``1706255621.71419``: trailing zeros may be
missing); they are parsed as floats, never matched as strings.
"""

from __future__ import annotations

import io
import os
import re
import struct
from pathlib import Path

import numpy as np

from prinet.storage import atomic_write

_STAMP = re.compile(r"^\d+(\.\d*)?$")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_TRAILER = b"IEND\xaeB`\x82"
#: Farthest label accepted, in metres from the LiDAR: far beyond any sensor's range, so a larger value is a
#: unit or format error (millimetres, a timestamp), not a position.
MAX_LABEL_M = 10_000.0


def _real(arr: np.ndarray) -> bool:
    """Whether an array holds real numbers (integers or floats; not complex, bool, strings or objects)."""
    return np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)


class DataFileError(ValueError):
    """A dataset file that cannot be used; ``path`` names it and the message says why."""

    def __init__(self, path: str | Path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


def parse_timestamp(stem: str) -> float:
    """Seconds from a file name's stem (``"1706255621.71419"``); ValueError when it is not a decimal number."""
    if not _STAMP.match(stem):
        raise ValueError(
            f"file name {stem!r} is not a timestamp (expected decimal seconds like 1706255621.71419)"
        )
    return float(stem)


def format_timestamp(t_us: int) -> str:
    """The MMAUD file-name text of an integer time in microseconds: trailing zeros dropped, as in the release.

    ``float(format_timestamp(t_us)) == t_us / 1e6`` exactly (both are the double nearest the same decimal).
    """
    if t_us < 0:
        raise ValueError(f"format_timestamp: expected a non-negative time in microseconds, found {t_us}")
    sec, frac = divmod(int(t_us), 1_000_000)
    text = f"{frac:06d}".rstrip("0")
    return f"{sec}.{text or '0'}"


def _load_npy(path: Path) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise DataFileError(path, f"not a readable .npy array ({exc})") from None
    if not isinstance(arr, np.ndarray):
        raise DataFileError(path, f"expected one array, found {type(arr).__name__}")
    return arr


def read_cloud(path: str | Path) -> np.ndarray:
    """Points of a cloud file, all-zero (padding) rows dropped.

    Accepts the release's ``(N, 3)`` float arrays, extra columns (only the first three are kept) and empty
    arrays of shape ``(0,)`` or ``(0, 3)``. Non-finite rows are kept for the consumer to drop and count.

    Shapes: returns (N, 3) float64, N >= 0.
    """
    path = Path(path)
    arr = _load_npy(path)
    if arr.size == 0:
        return np.zeros((0, 3), np.float64)
    if arr.ndim != 2 or arr.shape[1] < 3 or not _real(arr):
        raise DataFileError(path, f"expected a point cloud of shape (N, 3), found {arr.dtype} {arr.shape}")
    pts = np.asarray(arr[:, :3], dtype=np.float64)
    # NaN/inf rows (a driver's "no return") are kept: one bad point does not make the frame corrupt, and
    # the consumer drops and counts them (3DPCS reports them as ``non_finite``).
    return pts[np.any(pts != 0.0, axis=1)]


def read_label(path: str | Path) -> np.ndarray:
    """Ground-truth position; the release stores ``(3,)`` and sometimes ``(1, 3)``.

    Shapes: returns (3,) float64.
    """
    path = Path(path)
    arr = _load_npy(path)
    if arr.shape not in ((3,), (1, 3)) or not _real(arr):
        raise DataFileError(path, f"expected a label of shape (3,) or (1, 3), found {arr.dtype} {arr.shape}")
    label = np.asarray(arr, np.float64).reshape(3)  # (3,)
    if not np.all(np.isfinite(label)):
        raise DataFileError(path, "label holds NaN or infinite values")
    if np.abs(label).max() > MAX_LABEL_M:
        raise DataFileError(
            path, f"label {label.tolist()} lies beyond {MAX_LABEL_M:g} m of the LiDAR (expected metres)"
        )
    return label


def read_class(path: str | Path) -> int:
    """Drone class id of a ``class/<ts>.npy`` file (shape ``(1,)`` or a scalar, integral values)."""
    path = Path(path)
    arr = _load_npy(path)
    if arr.shape not in ((), (1,)) or not _real(arr):
        raise DataFileError(path, f"expected a class id of shape (1,), found {arr.dtype} {arr.shape}")
    value = arr.reshape(()).item()
    if float(value) != int(value) or int(value) < 0:
        raise DataFileError(path, f"expected a non-negative integer class id, found {value!r}")
    return int(value)


def read_bbox(path: str | Path) -> np.ndarray:
    """Simulator boxes ``[[u0, v0, u1, v1] left, [...] right]`` in rectified pixels.

    Shapes: returns (2, 4) float64 with u0 <= u1 and v0 <= v1.
    """
    path = Path(path)
    arr = _load_npy(path)
    if arr.shape != (2, 4) or not _real(arr):
        raise DataFileError(path, f"expected boxes of shape (2, 4), found {arr.dtype} {arr.shape}")
    box = np.asarray(arr, np.float64)
    if not np.all(np.isfinite(box)) or np.any(box[:, 2] < box[:, 0]) or np.any(box[:, 3] < box[:, 1]):
        raise DataFileError(
            path, f"boxes are not finite [u0, v0, u1, v1] with u0 <= u1, v0 <= v1: {box.tolist()}"
        )
    return box


def read_image_pair(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Left and right views of a side-by-side PNG (left = the first half of the columns).

    Shapes: returns ((H, W, 3), (H, W, 3)) uint8 RGB, from an (H, 2W) file.
    """
    import cv2

    path = Path(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise DataFileError(path, f"cannot read ({exc.strerror})") from None
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise DataFileError(path, "not a decodable PNG image")
    h, w2 = img.shape[:2]
    if w2 % 2:
        raise DataFileError(path, f"expected an even width (two views side by side), found {h} x {w2}")
    w = w2 // 2
    # BGR -> RGB per half in one SIMD pass each (faster than a reversed view + a contiguous copy)
    return cv2.cvtColor(img[:, :w], cv2.COLOR_BGR2RGB), cv2.cvtColor(img[:, w:], cv2.COLOR_BGR2RGB)


def check_png(path: str | Path) -> tuple[int, int]:
    """Cheap integrity check of a PNG without decoding it: signature, header and end marker.

    Returns the image size (height, width); raises :class:`DataFileError` for a truncated or foreign file.
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(24)
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(size - 12, 0))
            tail = fh.read(12)
    except OSError as exc:
        raise DataFileError(path, f"cannot read ({exc.strerror})") from None
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise DataFileError(path, "not a PNG file (bad signature or header)")
    if not tail.endswith(_PNG_TRAILER):
        raise DataFileError(path, "truncated PNG (no end marker)")
    width, height = struct.unpack(">II", head[16:24])
    return int(height), int(width)


def write_npy(path: str | Path, arr: np.ndarray) -> None:
    """Write one array as ``.npy`` atomically (temporary file + rename)."""
    buf = io.BytesIO()
    np.save(buf, np.asarray(arr), allow_pickle=False)
    atomic_write(Path(path), buf.getvalue())


def write_image_pair(path: str | Path, left: np.ndarray, right: np.ndarray, compression: int = 1) -> None:
    """Write two (H, W, 3) uint8 RGB views as one side-by-side PNG, atomically.

    Shapes: left, right (H, W, 3) uint8 -> file (H, 2W, 3).
    """
    import cv2

    if left.shape != right.shape or left.ndim != 3 or left.shape[2] != 3 or left.dtype != np.uint8:
        raise ValueError(
            f"write_image_pair: expected two (H, W, 3) uint8 views, found {left.shape} and {right.shape}"
        )
    bgr = np.concatenate([left, right], axis=1)[:, :, ::-1]  # (H, 2W, 3) RGB -> BGR
    # The SUB filter with Huffman-only coding is ~3x faster than zlib's defaults on noisy images and as small.
    params = [
        cv2.IMWRITE_PNG_COMPRESSION,
        int(compression),
        cv2.IMWRITE_PNG_FILTER,
        cv2.IMWRITE_PNG_FILTER_SUB,
    ]
    if compression > 0:
        params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
    ok, buf = cv2.imencode(".png", bgr, params)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    atomic_write(Path(path), buf.tobytes())


def write_text(path: str | Path, text: str) -> None:
    """Write a text file atomically."""
    atomic_write(Path(path), text.encode())
