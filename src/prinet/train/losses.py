"""The training objective: eq. (12)'s auxiliary-supervised localisation loss plus eq. (15)'s β·KL.

``L = λ1·L_fusion + λ2·L_img + λ3·L_depth + β·mean_b(KL_b)``, each ``L_*`` the MSE (or Smooth L1) of a
branch's estimate against the standardised target, averaged over batch and axes. Which terms exist depends on
the variant: ``L_fusion`` is always the loss of the model output ``ŷ = regress(encode(x))``; ``L_img`` and
``L_depth`` are added only when the image estimate ``y^c`` / depth estimate ``y^l`` is a separate head, not
the output itself (Image Only's output *is* ``y^c``, Depth Only's *is* ``y^l``, so they train on ``L_fusion``
alone and are not double-counted); each variant declares its terms where it is registered
(``prinet.models.register(auxiliary_losses=...)``). The KL exists only for the variational bottleneck.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from prinet.models.network import Latent, LocalizationModel
from prinet.train.config import LossConfig


@dataclass(frozen=True)
class LossTerms:
    """The objective and its parts (scalars; unused parts ``None``)."""

    total: Tensor
    fusion: Tensor
    img: Tensor | None = None
    depth: Tensor | None = None
    kl: Tensor | None = None

    def as_dict(self) -> dict[str, Tensor]:
        parts = {
            "loss": self.total,
            "loss_fusion": self.fusion,
            "loss_img": self.img,
            "loss_depth": self.depth,
            "kl": self.kl,
        }
        return {k: v for k, v in parts.items() if v is not None}


def regression_loss(pred: Tensor, target: Tensor, cfg: LossConfig) -> Tensor:
    """Mean over batch and axes of the MSE or Smooth L1 between ``pred`` and ``target``. Shapes: (B, 3) -> ()."""
    if cfg.loss == "mse":
        return F.mse_loss(pred, target)
    return F.smooth_l1_loss(pred, target, beta=cfg.smooth_l1_beta)


def auxiliary_terms(model: LocalizationModel) -> tuple[bool, bool]:
    """Whether ``model`` gets the ``L_img`` and ``L_depth`` terms (its registration declares them)."""
    return "img" in model.auxiliary_losses, "depth" in model.auxiliary_losses


def localization_loss(
    model: LocalizationModel,
    latent: Latent,
    pred: Tensor,
    target: Tensor,
    cfg: LossConfig,
    n_points: Tensor | None = None,
) -> LossTerms:
    """The objective for one batch. Shapes: pred, target (B, 3) standardised; latent as produced by ``encode``;
    n_points (B,) the depth-view points left per sample.

    ``L_depth`` averages over the samples whose depth view holds a point (all, without ``n_points``): a depth
    head has nothing to read in an empty view, and fitting one there biases its estimate on the others
    (docs/accuracy.md). The paper's data has no empty views; point dropout and ``--keep-no-points`` make them.
    """
    use_img, use_depth = auxiliary_terms(model)
    fusion = regression_loss(pred, target, cfg)
    total = cfg.lambda_fusion * fusion  # eq. (12), first term
    img = depth = kl = None
    if use_img and latent.y_img is not None:
        img = regression_loss(latent.y_img, target, cfg)
        total = total + cfg.lambda_img * img
    if use_depth and latent.y_depth is not None:
        seen = torch.ones_like(target[:, 0], dtype=torch.bool) if n_points is None else n_points > 0
        if seen.any():
            depth = regression_loss(latent.y_depth[seen], target[seen], cfg)
            total = total + cfg.lambda_depth * depth
    if latent.kl is not None:
        kl = latent.kl.mean()  # eq. (15): ½ Σ_j (μ² + σ² − log σ² − 1), per sample, then the batch mean
        total = total + cfg.beta * kl
    return LossTerms(total, fusion, img, depth, kl)
