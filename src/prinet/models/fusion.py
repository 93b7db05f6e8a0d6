"""Residual attention fusion (RAF, section IV-B-1): eqs. (9)-(10) and Table I "Cross Fusion", "Pre-branch"."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from prinet.models.encoders import D_FEATURE


class GateMLP(nn.Module):
    """``h_mlp^m`` of eq. (9): ``Linear_256->128 -> ReLU -> Linear_128->128``; the sigmoid is applied by the caller.

    Shapes: (B, 2d) -> (B, d)
    """

    def __init__(self, d: int = D_FEATURE) -> None:
        super().__init__()
        self.fc1 = nn.Linear(2 * d, d)
        self.fc2 = nn.Linear(d, d)

    def forward(self, x_f: Tensor) -> Tensor:
        return self.fc2(F.relu(self.fc1(x_f)))


class ResidualAttentionFusion(nn.Module):
    """Gates each modality from both, adds the gated feature back, and projects: ``x^pre`` of Table I.

    ``w^m = sigmoid(h^m([x^c; x^l]))`` (eq. 9), ``x~^m = x^m + x^m * w^m`` (eq. 10),
    ``x^n = [x~^c; x~^l]``, ``x^pre = ReLU(Linear_256->128(x^n))`` (Table I "Pre-branch").

    Shapes: x_c, x_l (B, d) -> (B, d)
    """

    def __init__(self, d: int = D_FEATURE) -> None:
        super().__init__()
        self.gate_c = GateMLP(d)
        self.gate_l = GateMLP(d)
        self.pre = nn.Linear(2 * d, d)

    def forward(self, x_c: Tensor, x_l: Tensor) -> Tensor:
        x_f = torch.cat([x_c, x_l], dim=1)  # (B, 2d)
        w_c = torch.sigmoid(self.gate_c(x_f))  # eq. (9), m = c
        w_l = torch.sigmoid(self.gate_l(x_f))  # eq. (9), m = l
        x_n = torch.cat([x_c + x_c * w_c, x_l + x_l * w_l], dim=1)  # eq. (10), (B, 2d)
        return F.relu(self.pre(x_n))  # Table I pre-branch, (B, d)
