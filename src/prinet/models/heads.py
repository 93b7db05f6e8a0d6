"""Regression heads: Table I "Auxiliary Heads" and "Task-specific Regressor" (eqs. (11)-(12))."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from prinet.models.encoders import D_FEATURE

CLAMP_STD = 8.0  # BoxPrior: standardised features are clamped to +-CLAMP_STD


def box_size_features(bbox: Tensor) -> Tensor:
    """``[1/s, log s]`` of box vectors ``bbox`` (eq. (6)), ``s`` the geometric mean of the normalised width and
    height (at least 1e-4): a pinhole images a drone of one size at depth z at ``f * size / z``, so ``1/s`` is
    linear in the depth. Shapes: (B, 8) -> (B, 2)"""
    s = (bbox[:, 6] * bbox[:, 7]).abs().sqrt().clamp(min=1e-4)  # (B,)
    return torch.stack([1.0 / s, s.log()], dim=1)


class BoxPrior(nn.Module):
    """``W f + b`` on the standardised box size features ``f`` (:func:`box_size_features`): the image head's
    prior under ``ModelConfig.box_prior``. Buffers, not parameters: set once before training to the
    least-squares fit of the training targets (:func:`prinet.train.prior.fit_box_prior`), zero until then.

    ``trust`` (3,) scales, per axis, how far the head's answer leaves its *anchor* for the full estimate
    ``line + fc(x^c)`` (:meth:`ImageHead.forward`): 1 (while training) the full estimate, 0 the anchor. The anchor
    is the closed form ``box_fit`` (:class:`prinet.train.baselines.BoxFit`: depth from ``log z = a + b log s``,
    bearing from the box centre's ray) where the run fitted it (``ranged``: a ``ray`` target space), else the line
    (a checkpoint from before it, or a ``lidar`` target space). ``trust`` is the least-squares scale on the
    validation flights, clamped to [0, 1] (:func:`prinet.train.prior.fit_image_trust`), fitted after the image
    branch trains (1 until then); on held-out flights the correction a ResNet learns from 2-px boxes carries to
    other flights only in part (docs/accuracy.md, "Regimes"). A state dict from before ``trust`` loads with 1,
    one from before the anchor with the line as the anchor (the behaviour then).

    ``range_coef`` (2,): ``(a, b)`` of ``log z = a + b log s`` (``s`` as :func:`box_size_features`'s);
    ``range_map`` (3, 2): the anchor's standardised target coordinates ``range_map[:, 0] + range_map[:, 1] z``.

    Shapes: bbox (B, 8) -> (B, 3)
    """

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(2))
        self.register_buffer("std", torch.ones(2))
        self.register_buffer("weight", torch.zeros(3, 2))
        self.register_buffer("bias", torch.zeros(3))
        self.register_buffer("trust", torch.ones(3))
        self.register_buffer("ranged", torch.tensor(False))
        self.register_buffer("range_coef", torch.zeros(2))
        self.register_buffer("range_map", torch.zeros(3, 2))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        state_dict.setdefault(prefix + "trust", torch.ones(3))  # a version-9 checkpoint: full trust
        for name in ("ranged", "range_coef", "range_map"):  # from before the anchor: the line is the anchor
            state_dict.setdefault(prefix + name, torch.zeros_like(getattr(self, name)))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def features(self, bbox: Tensor) -> Tensor:
        """The standardised box size features the line reads. Shapes: (B, 8) -> (B, 2)"""
        # a line is trusted near the sizes it was fitted on: beyond 8 standard deviations it stays flat
        return ((box_size_features(bbox) - self.mean) / self.std).clamp(-CLAMP_STD, CLAMP_STD)

    def forward(self, bbox: Tensor) -> Tensor:
        return self.features(bbox) @ self.weight.T + self.bias

    def anchor(self, bbox: Tensor, line: Tensor | None = None) -> Tensor:
        """What the head answers at zero trust: ``box_fit``'s position where ``ranged``, else the line (``line``:
        ``self(bbox)`` where the caller has it). Shapes: (B, 8) -> (B, 3)"""
        line = self(bbox) if line is None else line
        depth = torch.exp(self.range_coef[0] + self.range_coef[1] * box_size_features(bbox)[:, 1:])  # (B, 1)
        return torch.where(self.ranged, self.range_map[:, 0] + self.range_map[:, 1] * depth, line)


class ImageHead(nn.Module):
    """``H_c`` of eq. (11): the image base estimate ``y^c = Linear_128->3(x^c)``, with ``box_prior``
    (``ModelConfig.box_prior``, not in the paper) a correction of the fixed :class:`BoxPrior` line of the box
    vector: ``y^c = full + (1 - trust) (anchor - full)``, ``full = line + fc(x^c)`` (exactly ``full`` at the
    full trust it trains with).

    Shapes: x_c (B, 128), bbox (B, 8) -> (B, 3)
    """

    def __init__(self, d: int = D_FEATURE, box_prior: bool = False) -> None:
        super().__init__()
        self.fc = nn.Linear(d, 3)
        self.prior = BoxPrior() if box_prior else None

    def forward(self, x_c: Tensor, bbox: Tensor | None = None) -> Tensor:
        y = self.fc(x_c)
        if self.prior is None:
            return y
        if bbox is None:
            raise ValueError("ImageHead: a head with a box prior needs the box vector (bbox)")
        line = self.prior(bbox)
        full = line + y
        return full + (1.0 - self.prior.trust) * (self.prior.anchor(bbox, line) - full)


class MLPHead(nn.Module):
    """``Linear_in->64 -> ReLU -> Linear_64->out``: the depth head on ``x^l`` and the residual head on ``z``
    (``out`` 3), the class head on ``z`` (``out`` the number of classes, logits).

    Shapes: (B, in_dim) -> (B, out)
    """

    def __init__(self, in_dim: int, hidden: int = 64, out: int = 3) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_dim, hidden)
        self.fc2 = nn.Linear(hidden, out)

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

    ``trust`` (3,), a buffer, scales the residual per axis (:meth:`correction`). It is 1, eq. (11) exactly,
    except for PRI-Net's switch (``ModelConfig.empty_fallback``), where the residual corrects the image estimate
    on empty depth views only: there it is fitted after training as the least-squares scale of the residual,
    clamped to [0, 1], on every validation sample with its depth view emptied
    (:func:`prinet.train.prior.fit_residual_trust`), as the image head's :class:`BoxPrior` trust is. A state
    dict from before it existed loads with 1.

    Shapes: z (B, k), y_img (B, 3) -> (B, 3)
    """

    def __init__(self, k: int) -> None:
        super().__init__()
        self.residual = MLPHead(k)
        self.register_buffer("trust", torch.ones(3))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        state_dict.setdefault(prefix + "trust", torch.ones(3))  # a checkpoint from before it: full trust
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def correction(self, z: Tensor) -> Tensor:
        """The residual ``trust * H_F(z)``. Shapes: (B, k) -> (B, 3)"""
        return self.trust * self.residual(z)

    def forward(self, z: Tensor, y_img: Tensor) -> Tensor:
        return y_img + self.correction(z)  # eq. (11)
