"""The cache field table: every per-sample field a cache stores, its shape, its stored dtype, and how a
:class:`~prinet.models.Batch` holds it.

The cache writer (``prinet.preprocess.cache``), the cache reader, ``CacheDataset``, ``Batch`` and
``example_batch`` all derive from :data:`FIELDS`; nothing else spells out a field's shape. It sits at the
bottom of the package, beside ``config`` and ``storage``, and imports nothing: ``models`` import it without
``preprocess``, and preprocessing workers import it without ``torch`` (about 2 s per worker).

Shapes are per sample, with named sizes: ``Hc, Wc`` the crop size, ``C`` the geometric channels,
``Hd, Wd`` the depth-view size, ``P`` the padded point count (see :class:`InputSizes`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

Dim = int | str
BatchKind = Literal["image", "float", "int"]


@dataclass(frozen=True)
class Field:
    """One cache field. ``batch``: how ``Batch`` holds it (``image``: uint8 -> float in [0, 1]; ``float``:
    float32; ``int``: int64), ``None`` for a field the models never read (kept for evaluation and plots)."""

    name: str
    shape: tuple[Dim, ...]
    dtype: str
    batch: BatchKind | None
    doc: str


FIELDS: tuple[Field, ...] = (
    Field("left", (3, "Hc", "Wc"), "uint8", "image", "ROI crop of the rectified left view"),
    Field("right", (3, "Hc", "Wc"), "uint8", "image", "ROI crop of the rectified right view"),
    Field("full_left", (3, "Hc", "Wc"), "uint8", "image", "masked full left image (Image Only masked full)"),
    Field("bbox", (8,), "float32", "float", "box vector b of eq. (6), divided by the image size"),
    Field("box_px", (2, 4), "float32", "float", "detector boxes left/right, rectified pixels"),
    Field("view_px", (4,), "float32", None, "window the depth view covers, rectified left pixels"),
    Field("geo", ("C", "Hd", "Wd"), "float16", "float", "geometric tensor (3DPCS depth + channels)"),
    Field(
        "points", ("P", 3), "float32", "float", "depth-view frustum points, virtual camera frame, zero padded"
    ),
    Field("n_points", (), "int32", "int", "how many of the P points are real"),
    Field("target", (3,), "float32", "float", "UAV position in metres, NaN when unlabelled"),
    Field("class_id", (), "int16", None, "UAV class, -1 when unknown"),
    Field("t", (), "float64", None, "timestamp of the left image, s"),
)
FIELD_NAMES = tuple(f.name for f in FIELDS)
BATCH_FIELDS = tuple(f for f in FIELDS if f.batch is not None)


@dataclass(frozen=True)
class InputSizes:
    """The sizes a cache was made at, which are also the model's input sizes."""

    crop_hw: tuple[int, int]
    depth_hw: tuple[int, int]
    geo_channels: int
    max_points: int

    @property
    def dims(self) -> dict[str, int]:
        (hc, wc), (hd, wd) = self.crop_hw, self.depth_hw
        return {"Hc": hc, "Wc": wc, "C": self.geo_channels, "Hd": hd, "Wd": wd, "P": self.max_points}

    @classmethod
    def from_shapes(cls, shapes: Mapping[str, tuple[int, ...]]) -> InputSizes:
        """Read the sizes back from per-sample field shapes (a cache manifest's ``fields``)."""
        _, hc, wc = shapes["left"]
        c, hd, wd = shapes["geo"]
        p, _ = shapes["points"]
        return cls((int(hc), int(wc)), (int(hd), int(wd)), int(c), int(p))


def field_shapes(sizes: InputSizes) -> dict[str, tuple[tuple[int, ...], str]]:
    """Per-sample shape and stored dtype of every field at ``sizes``, in table order."""
    dims = sizes.dims
    return {f.name: (tuple(dims[d] if isinstance(d, str) else d for d in f.shape), f.dtype) for f in FIELDS}


__all__ = ["BATCH_FIELDS", "FIELDS", "FIELD_NAMES", "Field", "InputSizes", "field_shapes"]
