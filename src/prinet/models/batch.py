"""``Batch``: the typed model input the data loader yields, and a random one for tests and benchmarks.

Its fields, their shapes and dtypes are the model-facing rows of the cache field table
(:data:`prinet.fields.BATCH_FIELDS`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import Tensor

from prinet.fields import BATCH_FIELDS, field_shapes
from prinet.models.config import ModelConfig

#: Per field: the trailing shape after B (``None``: any size) and whether the dtype is an integer one.
_CHECKS = {
    **{
        f.name: (tuple(None if isinstance(d, str) else d for d in f.shape), f.batch == "int")
        for f in BATCH_FIELDS
    },
    "index": ((), True),
    "class_id": ((), True),
    "image_feature": ((None,), False),
}


@dataclass  # not frozen: Lightning's precision plugins (64-true, 16-true) rebuild batches field by field
class Batch:
    """One batch of model inputs; a field a variant does not use may be ``None``.

    - ``left``, ``right``: ROI crops of the rectified left/right views, float in [0, 1].
    - ``full_left``: the masked full left image (Image Only "masked full" strategy), float in [0, 1].
    - ``bbox``: the box vector b of eq. (6), ``[u_t, v_t, u_b, v_b, u_c, v_c, w, h]`` divided by image size.
    - ``box_px``: the left and right detector boxes ``[u0, v0, u1, v1]`` in rectified pixels (read by the
      ``stereo_box`` option only).
    - ``geo``: the geometric tensor (default channels: depth, u', v', hit mask, sparse depth).
    - ``points``: ROI-frustum LiDAR points in the virtual camera frame (metres), zero-padded to P;
      ``n_points``: how many of the P are real, per sample (integer dtype).
    - ``target``: UAV position (standardised or metres, as the trainer chooses), or ``None`` at inference.
    - ``index``: the samples' indices in their cache, set by the training loaders where the crops are as
      cached (no image noise), so that a frozen stereo encoder's output can be reused per sample;
      ``image_feature``: that reused output x^c (the models read it instead of the crops when set).
    - ``class_id``: the drone class label per sample (-1 unknown), set by the cache loaders for training.

    Images are not normalised here (the model applies ImageNet mean/std). Shapes and dtypes are checked
    on construction; a mismatch raises ``ValueError`` naming the field, expected and found.

    Shapes: left, right, full_left (B, 3, Hc, Wc); bbox (B, 8); box_px (B, 2, 4); geo (B, C, H, W);
    points (B, P, 3); n_points (B,); target (B, 3); index (B,); image_feature (B, 128);
    class_id (B,)
    """

    left: Tensor | None = None
    right: Tensor | None = None
    full_left: Tensor | None = None
    bbox: Tensor | None = None
    box_px: Tensor | None = None
    geo: Tensor | None = None
    points: Tensor | None = None
    n_points: Tensor | None = None
    target: Tensor | None = None
    index: Tensor | None = None
    image_feature: Tensor | None = None
    class_id: Tensor | None = None

    def __post_init__(self) -> None:
        sizes = {}
        for name, (tail, integer) in _CHECKS.items():
            value = getattr(self, name)
            if value is None:
                continue
            if not isinstance(value, Tensor):
                raise ValueError(f"Batch.{name}: expected a torch.Tensor, found {type(value).__name__}")
            expected = "(B" + "".join(f", {'*' if t is None else t}" for t in tail) + ")"
            if value.dim() != 1 + len(tail) or any(
                t is not None and t != s for t, s in zip(tail, value.shape[1:])
            ):
                raise ValueError(f"Batch.{name}: expected shape {expected}, found {tuple(value.shape)}")
            if integer == value.is_floating_point():
                kind = "an integer" if integer else "a floating-point"
                raise ValueError(f"Batch.{name}: expected {kind} dtype, found {value.dtype}")
            sizes[name] = int(value.shape[0])
        if len(set(sizes.values())) > 1:
            raise ValueError(f"Batch: fields disagree on the batch size B: {sizes}")
        if self.points is not None and self.n_points is None:  # n_points alone is the empty-view flag
            raise ValueError("Batch.points: needs Batch.n_points (how many of the P points are real)")
        if self.left is not None and self.right is not None and self.left.shape != self.right.shape:
            raise ValueError(
                f"Batch.right: expected the shape of Batch.left {tuple(self.left.shape)}, found {tuple(self.right.shape)}"
            )

    @property
    def batch_size(self) -> int:
        """B, from the first field that is set."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is not None:
                return value.shape[0]
        raise ValueError("Batch: every field is None")

    def require(self, name: str, user: str) -> Tensor:
        """Field ``name``, or a ``ValueError`` saying that ``user`` (a model variant) needs it."""
        value = getattr(self, name)
        if value is None:
            raise ValueError(f"Batch.{name} is None, but model {user!r} needs it")
        return value

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Batch:
        """A copy with every tensor on ``device`` (Lightning calls this to move batches)."""
        moved = {
            f.name: None
            if getattr(self, f.name) is None
            else getattr(self, f.name).to(device, non_blocking=non_blocking)
            for f in dataclasses.fields(self)
        }
        return Batch(**moved)


EXAMPLE_IMAGE_PX = torch.tensor([640.0, 480.0, 640.0, 480.0])  # (W, H, W, H) the example boxes are drawn in


def example_batch(cfg: ModelConfig, batch_size: int = 2, seed: int = 0, with_target: bool = True) -> Batch:
    """A random batch with every field set at ``cfg``'s sizes, for tests, benchmarks and export tracing.

    Values lie in plausible ranges (images in [0, 1], boxes inside the unit square, points 5-50 m in front
    of the camera, 1..P real points per sample, the rest zero padding); they carry no scene.
    """
    g = torch.Generator().manual_seed(seed)
    B, P = batch_size, cfg.max_points
    shapes = {name: shape for name, (shape, _) in field_shapes(cfg.input_sizes).items()}
    corners = torch.rand(B, 2, 2, generator=g).sort(dim=1).values  # (B, [top-left, bottom-right], (u, v))
    top_left, bottom_right = corners[:, 0], corners[:, 1]  # (B, 2)
    bbox = torch.cat([top_left, bottom_right, (top_left + bottom_right) / 2, bottom_right - top_left], dim=1)
    depth_m = 5.0 + 45.0 * torch.rand(B, P, 1, generator=g)  # (B, P, 1)
    lateral_m = depth_m * (torch.rand(B, P, 2, generator=g) - 0.5) * 0.2  # (B, P, 2)
    n_points = torch.randint(1, P + 1, (B,), generator=g)
    real = (torch.arange(P)[None, :] < n_points[:, None])[:, :, None]  # (B, P, 1)
    images = {f.name: torch.rand(B, *shapes[f.name], generator=g) for f in BATCH_FIELDS if f.batch == "image"}
    left_px = bbox[:, :4] * EXAMPLE_IMAGE_PX  # (B, 4) the box in a 640 x 480 image
    disparity = torch.rand(B, 1, generator=g) * 3.0  # (B, 1) 0-3 px
    right_px = left_px - disparity * torch.tensor([1.0, 0.0, 1.0, 0.0])  # shifted left in the right view
    return Batch(
        **images,  # (B, 3, Hc, Wc) each
        bbox=bbox,  # (B, 8)
        box_px=torch.stack([left_px, right_px], dim=1),  # (B, 2, 4)
        geo=torch.rand(B, *shapes["geo"], generator=g),  # (B, C, Hd, Wd)
        points=torch.cat([lateral_m, depth_m], dim=2) * real,  # (B, P, 3), zero padding
        n_points=n_points,
        target=torch.randn(B, *shapes["target"], generator=g) if with_target else None,
    )
