"""The k-dimensional bottleneck between fused feature and regressor (section IV-C, Table I, Table II).

``VariationalBottleneck`` is the VIB of eqs. (13)-(15): a diagonal Gaussian posterior with mean and
log-variance heads ``Linear_128->k``, the reparameterisation ``z = mu + eps * exp(0.5 log sigma^2)`` while
training and ``z = mu`` in eval mode. ``DeterministicBottleneck`` is Table II's "MLP" alternative: the
same ``Linear_128->k`` as the mean head, with no noise and no KL term.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from prinet.models.encoders import D_FEATURE


def kl_divergence(mu: Tensor, logvar: Tensor) -> Tensor:
    """``KL(N(mu, sigma^2) || N(0, I))`` per sample: ``0.5 * sum_j (mu_j^2 + sigma_j^2 - log sigma_j^2 - 1)``.

    The bracket of eq. (15) summed over the k latent dimensions, with its 1/2 and without beta (the
    training loss multiplies by beta). Non-negative; exactly 0 at ``mu = 0, logvar = 0``.

    Shapes: mu, logvar (B, k) -> (B,)
    """
    return 0.5 * (mu.square() + logvar.exp() - logvar - 1.0).sum(dim=1)


class VariationalBottleneck(nn.Module):
    """Posterior ``p(z | x^pre) = N(mu, diag(sigma^2))`` and a sample from it (Table I "Information Bottleneck").

    ``forward`` returns ``(z, mu, logvar)``; ``z`` is a reparameterised sample in training mode (noise from
    torch's global generator, like dropout) and ``mu`` in eval mode, so inference is deterministic.

    Shapes: (B, 128) -> z, mu, logvar (B, k)
    """

    def __init__(self, k: int, d: int = D_FEATURE) -> None:
        super().__init__()
        self.k = k
        self.mu = nn.Linear(d, k)
        self.logvar = nn.Linear(d, k)

    def forward(self, x_pre: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        mu = self.mu(x_pre)  # Table I: mu = Linear_128->k(x^pre)
        logvar = self.logvar(x_pre)  # Table I: log sigma^2 = Linear_128->k(x^pre)
        if not self.training:
            return mu, mu, logvar
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)  # reparameterisation (Table I)
        return z, mu, logvar


class DeterministicBottleneck(nn.Module):
    """Table II's deterministic "MLP" bottleneck: ``z = Linear_128->k(x^pre)``.

    Shapes: (B, 128) -> (B, k)
    """

    def __init__(self, k: int, d: int = D_FEATURE) -> None:
        super().__init__()
        self.k = k
        self.fc = nn.Linear(d, k)

    def forward(self, x_pre: Tensor) -> Tensor:
        return self.fc(x_pre)
