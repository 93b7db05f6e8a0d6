"""Regression heads: Table I "Auxiliary Heads" and "Task-specific Regressor" (eqs. (11)-(12))."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from prinet.models.encoders import D_FEATURE


class ImageHead(nn.Module):
    """``H_c`` of eq. (11): the image base estimate ``y^c = Linear_128->3(x^c)``.

    Shapes: (B, 128) -> (B, 3)
    """

    def __init__(self, d: int = D_FEATURE) -> None:
        super().__init__()
        self.fc = nn.Linear(d, 3)

    def forward(self, x_c: Tensor) -> Tensor:
        return self.fc(x_c)


class MLPHead(nn.Module):
    """``Linear_in->64 -> ReLU -> Linear_64->3``: the depth head on ``x^l`` and the residual head on ``z``.

    Shapes: (B, in_dim) -> (B, 3)
    """

    def __init__(self, in_dim: int, hidden: int = 64) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_dim, hidden)
        self.fc2 = nn.Linear(hidden, 3)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.relu(self.fc1(x)))


class DepthHead(MLPHead):
    """``H_l`` of eq. (12): the depth-branch estimate ``y^l = MLPHead(x^l)``, plus, with ``prior_dim`` C > 0
    (``ModelConfig.depth_prior``, not in the paper), a linear map of the C standardised channel means of the
    geometric tensor (:meth:`prinet.models.encoders.DepthEncoder.features`): ``y^l = MLPHead(x^l) + W s + b``.

    ``W, b`` start at zero here; training sets them to the least-squares fit of the training targets on ``s``
    before the first step (:func:`prinet.train.prior.fit_depth_prior`): the mean depth of a view's LiDAR hits
    is the UAV's depth to within ~0.1 m, a line a few hundred Adam steps cannot draw from zero (each weight
    moves at most ~lr per step) and 18 convolutions only approximate. The MLP learns what the line misses.

    Shapes: x (B, in_dim), stats (B, C) -> (B, 3)
    """

    def __init__(self, in_dim: int, prior_dim: int = 0) -> None:
        super().__init__(in_dim)
        self.prior = nn.Linear(prior_dim, 3) if prior_dim else None
        if self.prior is not None:
            nn.init.zeros_(self.prior.weight)
            nn.init.zeros_(self.prior.bias)

    def forward(self, x: Tensor, stats: Tensor | None = None) -> Tensor:
        y = super().forward(x)
        if self.prior is None:
            return y
        if stats is None:
            raise ValueError("DepthHead: a head with a prior needs the channel means (stats)")
        return y + self.prior(stats)


class ResidualRegressor(nn.Module):
    """The task regressor of eq. (11): ``y = y^c + Linear_64->3(ReLU(Linear_k->64(z)))``.

    The residual ``Delta y = H_F`` is computed from the k-dim latent only, so a server holding this module
    needs nothing from the edge but ``z`` and the 3-value base estimate ``y^c``.

    Shapes: z (B, k), y_img (B, 3) -> (B, 3)
    """

    def __init__(self, k: int) -> None:
        super().__init__()
        self.residual = MLPHead(k)

    def forward(self, z: Tensor, y_img: Tensor) -> Tensor:
        return y_img + self.residual(z)  # eq. (11)
