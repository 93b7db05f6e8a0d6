"""PointNet encoder: the point-cloud baseline of section V-C, in place of 3DPCS + the depth encoder.

A vanilla PointNet (Qi et al., 2017) without the input/feature T-Nets: a shared per-point MLP
``3 -> 64 -> 64 -> 128 -> 1024`` (ReLU after each), a max pool over the valid points, then
``ReLU(Linear_1024->128) -> Drop(0.2)`` so its output ``x^l`` has the depth encoder's width and placement
of ReLU/dropout, and the same fusion and bottleneck follow. The per-point layers carry no BatchNorm:
batches are zero-padded to ``P`` points with a count per sample, and BatchNorm statistics would mix the
padding in. Coordinates are divided by ``point_scale_m`` so that inputs tens of metres away stay O(1).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from prinet.models.encoders import D_FEATURE

POINT_MLP = (64, 64, 128, 1024)
"""Widths of the shared per-point MLP (PointNet's classification network)."""


class PointNetEncoder(nn.Module):
    """Feature ``x^l`` of a padded batch of ROI-frustum points (virtual camera frame, metres).

    Points at index ``>= n_points[b]`` are padding and never reach the pooled feature. Per-point features
    are ReLU outputs (>= 0), so zeroing the padding leaves the max over the valid points unchanged, and a
    sample with an empty frustum pools to the zero vector ("no LiDAR evidence").

    Shapes: points (B, P, 3), n_points (B,) -> (B, 128)
    """

    def __init__(self, point_scale_m: float = 10.0, dropout: float = 0.2) -> None:
        super().__init__()
        if point_scale_m <= 0:
            raise ValueError(f"PointNetEncoder point_scale_m: expected > 0, found {point_scale_m}")
        self.point_scale_m = point_scale_m
        widths = (3, *POINT_MLP)
        self.point_mlp = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.fc = nn.Linear(POINT_MLP[-1], D_FEATURE)
        self.drop = nn.Dropout(dropout)

    def forward(self, points: Tensor, n_points: Tensor) -> Tensor:
        B, P, _ = points.shape
        x = points / self.point_scale_m  # (B, P, 3)
        for layer in self.point_mlp:
            x = F.relu(layer(x))  # (B, P, width), shared over points
        valid = torch.arange(P, device=points.device)[None, :] < n_points[:, None]  # (B, P)
        x = (x * valid[:, :, None].to(x.dtype)).amax(dim=1)  # (B, 1024); padding contributes 0 <= max
        return self.drop(F.relu(self.fc(x)))  # (B, 128)
