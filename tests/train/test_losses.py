"""The objective of eq. (12) + (15): which terms each variant gets, and their weights."""

import pytest
import torch
import torch.nn.functional as F

from prinet.models import Latent, build_model
from prinet.profiles import model_profile
from prinet.train.config import TrainConfig
from prinet.train.losses import auxiliary_terms, localization_loss

CFG = model_profile("quick")


def _latent(kl: bool = True, y_img: bool = True) -> Latent:
    g = torch.Generator().manual_seed(0)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    return Latent(
        z=r(4, 8),
        y_img=r(4, 3) if y_img else None,
        mu=r(4, 8),
        logvar=r(4, 8),
        y_depth=r(4, 3),
        kl=r(4).abs() if kl else None,
    )


@pytest.fixture(scope="module")
def models():
    with torch.device("meta"):
        return {
            n: build_model(n, CFG)
            for n in ("prinet", "prinet_mlp", "image_only", "depth_only", "simple_concat")
        }


def test_prinet_gets_every_term_with_its_weight(models):
    latent, pred, target = _latent(), torch.randn(4, 3), torch.randn(4, 3)
    cfg = TrainConfig(lambda_fusion=0.7, lambda_img=0.2, lambda_depth=0.3, beta=0.01)
    terms = localization_loss(models["prinet"], latent, pred, target, cfg.objective)
    fusion, img = F.mse_loss(pred, target), F.mse_loss(latent.y_img, target)
    depth, kl = F.mse_loss(latent.y_depth, target), latent.kl.mean()
    torch.testing.assert_close(terms.total, 0.7 * fusion + 0.2 * img + 0.3 * depth + 0.01 * kl)
    torch.testing.assert_close(terms.kl, kl)
    assert set(terms.as_dict()) == {"loss", "loss_fusion", "loss_img", "loss_depth", "kl"}


def test_single_modality_variants_train_on_their_output_only(models):
    assert auxiliary_terms(models["image_only"]) == (False, False)  # declared at registration: none
    assert auxiliary_terms(models["depth_only"]) == (False, False)
    assert auxiliary_terms(models["prinet"]) == auxiliary_terms(models["simple_concat"]) == (True, True)
    pred, target = torch.randn(4, 3), torch.randn(4, 3)
    cfg = TrainConfig(lambda_fusion=1.0)
    img_latent = Latent(z=torch.randn(4, 128), y_img=pred)  # Image Only: y^c is the output
    terms = localization_loss(models["image_only"], img_latent, pred, target, cfg.objective)
    torch.testing.assert_close(terms.total, F.mse_loss(pred, target))
    assert terms.img is None and terms.depth is None and terms.kl is None
    depth_latent = Latent(z=torch.randn(4, 128), y_img=None, y_depth=pred)
    terms = localization_loss(models["depth_only"], depth_latent, pred, target, cfg.objective)
    torch.testing.assert_close(terms.total, F.mse_loss(pred, target))


def test_deterministic_bottleneck_has_no_kl_and_smooth_l1_is_used(models):
    latent, pred, target = _latent(kl=False), 3 * torch.randn(4, 3), torch.randn(4, 3)
    cfg = TrainConfig(loss="smooth_l1", smooth_l1_beta=0.5, lambda_img=0.0, lambda_depth=0.0, beta=1.0)
    terms = localization_loss(models["prinet_mlp"], latent, pred, target, cfg.objective)
    assert terms.kl is None
    torch.testing.assert_close(terms.total, F.smooth_l1_loss(pred, target, beta=0.5))
    assert not torch.allclose(terms.total, F.mse_loss(pred, target))


def test_depth_term_skips_empty_depth_views(models):
    """L_depth averages over the samples with a depth-view point; the output's term keeps every sample."""
    latent, pred, target = _latent(), torch.randn(4, 3), torch.randn(4, 3)
    cfg = TrainConfig(lambda_fusion=1.0, lambda_img=0.0, lambda_depth=1.0, beta=0.0).objective
    terms = localization_loss(models["prinet"], latent, pred, target, cfg, torch.tensor([0, 5, 0, 1]))
    seen = [1, 3]
    torch.testing.assert_close(terms.depth, F.mse_loss(latent.y_depth[seen], target[seen]))
    torch.testing.assert_close(terms.fusion, F.mse_loss(pred, target))
    empty = localization_loss(models["prinet"], latent, pred, target, cfg, torch.zeros(4, dtype=torch.long))
    assert empty.depth is None and "loss_depth" not in empty.as_dict()
    torch.testing.assert_close(empty.total, F.mse_loss(pred, target))
    every = localization_loss(models["prinet"], latent, pred, target, cfg)  # no n_points: all samples
    torch.testing.assert_close(every.depth, F.mse_loss(latent.y_depth, target))
