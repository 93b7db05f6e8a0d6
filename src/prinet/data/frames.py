"""Frame and Sample: what the reader hands out (file handles with timestamps, loaded on demand).

A :class:`Frame` is one file of one modality (``Image/<ts>.png``, ``livox_avia/<ts>.npy`` ...) with its
timestamp parsed from the name. A :class:`Sample` is the set of frames paired to one reference timestamp
(a ground-truth time, or a LiDAR frame time when labels are withheld). Nothing is read from disk until a
``load_*`` method is called, so listing a large dataset is cheap; every loader raises
:class:`prinet.data.files.DataFileError` (a ``ValueError``) naming the file when the file is corrupt.

Modality names are MMAUD's folder names (constants below); the simulator adds ``bbox``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prinet.data import files

IMAGE = "Image"
AVIA = "livox_avia"
MID360 = "lidar_360"
RADAR = "radar_enhance_pcl"
LABEL = "ground_truth"
CLASS = "class"
BBOX = "bbox"

#: Point-cloud modalities of the MMAUD release, in the release's order.
CLOUD_MODALITIES = (AVIA, MID360, RADAR)
#: Every modality folder the reader knows (the last one only in simulator output).
MODALITIES = (IMAGE, AVIA, MID360, RADAR, LABEL, CLASS, BBOX)
#: File suffix of each modality.
SUFFIX = {
    IMAGE: ".png",
    AVIA: ".npy",
    MID360: ".npy",
    RADAR: ".npy",
    LABEL: ".npy",
    CLASS: ".npy",
    BBOX: ".npy",
}


@dataclass(frozen=True)
class Frame:
    """One file of one modality: ``t`` in seconds (ROS time parsed from the file name as a float)."""

    modality: str
    t: float
    path: Path

    def load(self):
        """Read the file: images give ``(left, right)``; clouds ``(N, 3)``; labels ``(3,)``; class an int;
        boxes ``(2, 4)``."""
        if self.modality == IMAGE:
            return files.read_image_pair(self.path)
        if self.modality in CLOUD_MODALITIES:
            return files.read_cloud(self.path)
        if self.modality == LABEL:
            return files.read_label(self.path)
        if self.modality == CLASS:
            return files.read_class(self.path)
        if self.modality == BBOX:
            return files.read_bbox(self.path)
        raise ValueError(f"Frame.load: unknown modality {self.modality!r} (known: {', '.join(MODALITIES)})")


@dataclass(frozen=True)
class Sample:
    """The frames paired to one reference timestamp, with lazy loaders.

    ``sequence`` is the sequence key (``"train/seq0001"``), ``t`` the reference time (s), ``reference`` the
    modality that defined it, ``frames`` the paired frame of each modality found within the gate (required
    modalities are always present; optional ones only when a frame was close enough).

    Shapes: load_images -> ((H, W, 3), (H, W, 3)) uint8 RGB; load_cloud -> (N, 3) float64 metres in the
    LiDAR frame L (all-zero rows dropped, N may be 0); load_label -> (3,) float64 metres in L;
    load_bbox -> (2, 4) float64 [[u0, v0, u1, v1] left, [...] right] in rectified pixels.
    """

    sequence: str
    t: float
    reference: str
    frames: Mapping[str, Frame] = field(default_factory=dict)

    def has(self, modality: str) -> bool:
        """True when a frame of ``modality`` was paired to this sample."""
        return modality in self.frames

    def timestamp(self, modality: str) -> float | None:
        """Time (s) of the paired frame of ``modality``, or None when none was paired."""
        frame = self.frames.get(modality)
        return None if frame is None else frame.t

    def load_images(self) -> tuple[np.ndarray, np.ndarray]:
        """The (left, right) fisheye views, each (H, W, 3) uint8 RGB."""
        return files.read_image_pair(self._frame(IMAGE).path)

    def load_cloud(self, modality: str) -> np.ndarray:
        """Points (N, 3) float64 of a cloud modality (``livox_avia``, ``lidar_360``, ``radar_enhance_pcl``)."""
        if modality not in CLOUD_MODALITIES:
            raise ValueError(
                f"load_cloud: {modality!r} is not a point-cloud modality ({', '.join(CLOUD_MODALITIES)})"
            )
        return files.read_cloud(self._frame(modality).path)

    def load_clouds(self) -> dict[str, np.ndarray]:
        """Every paired point cloud, by modality name."""
        return {m: files.read_cloud(f.path) for m, f in self.frames.items() if m in CLOUD_MODALITIES}

    def load_label(self) -> np.ndarray | None:
        """Ground-truth prism position (3,) float64 in L, or None when the sequence has no labels."""
        frame = self.frames.get(LABEL)
        return None if frame is None else files.read_label(frame.path)

    def load_class(self) -> int | None:
        """Drone class id, or None when the sequence has no class files."""
        frame = self.frames.get(CLASS)
        return None if frame is None else files.read_class(frame.path)

    def load_bbox(self) -> np.ndarray | None:
        """Simulator box (2, 4) of the paired image, or None (real data, or the drone out of view)."""
        frame = self.frames.get(BBOX)
        return None if frame is None else files.read_bbox(frame.path)

    def _frame(self, modality: str) -> Frame:
        try:
            return self.frames[modality]
        except KeyError:
            raise ValueError(
                f"sample {self.sequence} @ {self.t:.6f}: no {modality!r} frame paired "
                f"(paired: {', '.join(self.frames) or 'none'})"
            ) from None
