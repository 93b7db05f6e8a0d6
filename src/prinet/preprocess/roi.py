"""ROI inputs of the image branch: the box vector of eq. (6), crop boxes, crops, input strategies, occlusion.

Boxes are ``[u0, v0, u1, v1]`` in rectified pixels (pixel centres at integers; see docs/conventions.md).
The *detector box* is what the detector returned; the *crop box* is that box grown by ``context`` (and to at
least ``min_size_px``, square by default) so that a drone of a few pixels keeps some surroundings. Crops are
rendered straight from the raw fisheye through the crop's own pinhole camera (one resampling, no
intermediate full-frame rectification): see :class:`prinet.preprocess.rectify.Rectifier`.

The three image input strategies of the paper's first experiment (Fig. 2) are the fields of a sample:
``roi_bbox`` = crops + box vector, ``roi`` = crops only, ``masked_full`` = the whole rectified left view with
everything outside the detector box blacked out, resized to the crop size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

STRATEGIES = ("roi_bbox", "roi", "masked_full")
#: Occlusion squares are defined on 224-px crops (the paper's) and scaled to the profile's crop size.
OCCLUSION_REFERENCE_PX = 224


@dataclass(frozen=True)
class RoiConfig:
    """How detector boxes become crops.

    - ``crop_hw``: (H^c, W^c) of the crops (paper: 224 x 224).
    - ``context``: the crop box is the detector box scaled by this about its centre.
    - ``min_size_px``: smallest crop box side, rectified pixels (tiny drones get a useful window).
    - ``square``: make the crop box square (no anisotropic stretch of the drone).
    """

    crop_hw: tuple[int, int] = (224, 224)
    context: float = 2.0
    min_size_px: float = 24.0
    square: bool = True

    def __post_init__(self) -> None:
        if len(self.crop_hw) != 2 or min(self.crop_hw) < 1:
            raise ValueError(f"RoiConfig.crop_hw: expected (H, W) >= 1, found {self.crop_hw}")
        if not self.context >= 1.0:
            raise ValueError(f"RoiConfig.context: expected >= 1, found {self.context!r}")
        if not self.min_size_px > 0:
            raise ValueError(f"RoiConfig.min_size_px: expected > 0, found {self.min_size_px!r}")


def check_box(box: ArrayLike, name: str = "box") -> np.ndarray:
    """Validate a ``[u0, v0, u1, v1]`` box (finite, u1 > u0, v1 > v0). Shapes: (4,) -> (4,) float64."""
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (4,) or not np.all(np.isfinite(b)) or b[2] <= b[0] or b[3] <= b[1]:
        raise ValueError(
            f"{name}: expected finite [u0, v0, u1, v1] with u1 > u0, v1 > v0, found {b.tolist()}"
        )
    return b


def box_vector(box: ArrayLike, image_hw: tuple[int, int]) -> np.ndarray:
    """Eq. (6): ``b = [u_t, v_t, u_b, v_b, u_c, v_c, w, h]``, every value divided by the image width (u, w)
    or height (v, h), so b lies in [0, 1] for a box inside the image.

    Shapes: box (4,) -> (8,) float32.
    """
    u0, v0, u1, v1 = check_box(box)
    h, w = image_hw
    return np.array(
        [u0 / w, v0 / h, u1 / w, v1 / h, (u0 + u1) / 2 / w, (v0 + v1) / 2 / h, (u1 - u0) / w, (v1 - v0) / h],
        np.float32,
    )


def crop_box(box: ArrayLike, config: RoiConfig) -> np.ndarray:
    """The crop window of a detector box: grown by ``context``, to ``min_size_px``, square if asked.

    The window may extend past the image; what lies outside renders black. Shapes: (4,) -> (4,) float64.
    """
    u0, v0, u1, v1 = check_box(box)
    cu, cv = (u0 + u1) / 2, (v0 + v1) / 2
    w, h = (u1 - u0) * config.context, (v1 - v0) * config.context
    if config.square:
        w = h = max(w, h)
    w, h = max(w, config.min_size_px), max(h, config.min_size_px)
    return np.array([cu - w / 2, cv - h / 2, cu + w / 2, cv + h / 2])


def box_pixels(box: ArrayLike, image_hw: tuple[int, int]) -> tuple[slice, slice]:
    """Rows and columns of the pixels whose centres lie inside ``box``, clipped to the image."""
    u0, v0, u1, v1 = check_box(box)
    h, w = image_hw
    rows = slice(int(np.clip(np.ceil(v0), 0, h)), int(np.clip(np.floor(v1) + 1, 0, h)))
    cols = slice(int(np.clip(np.ceil(u0), 0, w)), int(np.clip(np.floor(u1) + 1, 0, w)))
    return rows, cols


def mask_outside_box(image: np.ndarray, box: ArrayLike) -> np.ndarray:
    """The masked-full strategy: a copy of ``image`` with every pixel whose centre is outside ``box`` black.

    Shapes: image (H, W, 3) -> (H, W, 3), same dtype.
    """
    rows, cols = box_pixels(box, image.shape[:2])
    out = np.zeros_like(image)
    out[rows, cols] = image[rows, cols]
    return out


def occlusion_squares(
    crop_hw: tuple[int, int], mask_size_px: float, n_squares: int, rng: np.random.Generator
) -> np.ndarray:
    """Boolean mask of ``n_squares`` random squares of side ``mask_size_px`` (defined at 224-px crops, scaled
    to ``crop_hw``), placed uniformly so each lies fully inside the crop. True = occluded.

    Shapes: -> (H, W) bool.
    """
    if mask_size_px < 0:
        raise ValueError(f"mask_size_px: expected >= 0, found {mask_size_px!r}")
    h, w = crop_hw
    side = int(round(mask_size_px * min(h, w) / OCCLUSION_REFERENCE_PX))
    mask = np.zeros((h, w), bool)
    if side <= 0 or n_squares <= 0:
        return mask
    side = min(side, h, w)
    for _ in range(n_squares):
        r = int(rng.integers(0, h - side + 1))
        c = int(rng.integers(0, w - side + 1))
        mask[r : r + side, c : c + side] = True
    return mask
