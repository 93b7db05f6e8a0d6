"""The KL of eq. (15) against torch.distributions, and its defining properties."""

import torch
from torch.distributions import Normal

from prinet.models import kl_divergence


def test_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mu = torch.randn(5, 7, generator=g, dtype=torch.float64) * 2
    logvar = torch.randn(5, 7, generator=g, dtype=torch.float64) * 3
    reference = torch.distributions.kl_divergence(Normal(mu, (0.5 * logvar).exp()), Normal(0.0, 1.0)).sum(1)
    torch.testing.assert_close(kl_divergence(mu, logvar), reference, rtol=1e-12, atol=1e-12)


def test_non_negative_and_zero_only_at_prior():
    g = torch.Generator().manual_seed(1)
    mu, logvar = torch.randn(100, 8, generator=g) * 3, torch.randn(100, 8, generator=g) * 3
    assert (kl_divergence(mu, logvar) > 0).all()
    assert torch.equal(kl_divergence(torch.zeros(3, 8), torch.zeros(3, 8)), torch.zeros(3))


def test_known_value_per_sample_sum_over_k():
    # mu = 1, sigma^2 = 1 in each of k = 4 dims: 0.5 * 4 * (1 + 1 - 0 - 1) = 2.
    mu, logvar = torch.tensor([[1.0, 1, 1, 1], [0, 0, 0, 0]]), torch.zeros(2, 4)
    assert torch.equal(kl_divergence(mu, logvar), torch.tensor([2.0, 0.0]))
    # sigma^2 = e in one dim: 0.5 * (e - 1 - 1).
    torch.testing.assert_close(
        kl_divergence(torch.zeros(1, 1), torch.ones(1, 1)), 0.5 * (torch.e - 2) * torch.ones(1)
    )
