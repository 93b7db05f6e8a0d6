"""The branch heads' priors (``ModelConfig.depth_prior``, ``box_prior``), fitted in closed form before the first step.

A view's LiDAR hits measure the UAV's depth directly: on the quick data the mean depth of the hits is the
depth to within ~0.1 m, and a line from it is what a depth branch should start from. Gradient descent draws that
line badly in a CPU step budget: Adam moves each weight by at most about its learning rate per step, so from zero
a few hundred steps at 1e-3 reach a slope of ~0.2 where the target needs ~1. :func:`fit_depth_prior` therefore sets
the prior (:class:`prinet.models.heads.DepthHead`) to the least-squares fit of the standardised training targets on
the standardised channel means, and the standardisation to those means' statistics; the network then learns what
the line misses. Fitted on the samples whose view holds a point, like the depth loss (``L_depth``).

The image head's box prior (:class:`prinet.models.heads.BoxPrior`) is the same idea for the box: the closed form
``box_fit`` draws (depth from the box size), as a least-squares line of the standardised targets on the box size
features, fitted on every training sample (:func:`fit_box_prior`), with ``box_fit`` itself beside it as the
anchor. Without the line Image Only, trained by MSE, pulls the far (small-box) drones towards the mean range and
loses to ``box_fit`` there (docs/accuracy.md, "Regimes"). After training, :func:`fit_image_trust` shrinks the
network's estimate towards ``box_fit`` as far as the validation flights ask (``BoxPrior.trust``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
import torch

from prinet.models.batch import Batch
from prinet.models.encoders import geo_channel_means
from prinet.models.heads import DepthHead, ImageHead, box_size_features
from prinet.models.network import LocalizationModel
from prinet.preprocess.cache import Cache
from prinet.preprocess.dataset import CacheDataset, NoiseConfig, collate_batches
from prinet.train.baselines import BoxFit
from prinet.train.data import NO_NOISE
from prinet.train.targets import TargetSpace

log = logging.getLogger(__name__)
CHUNK = 256  # samples read per step: the geometric tensors of a large cache are never all in memory
#: Every LiDAR point dropped: a view as the switch answers it with its image estimate (and the residual).
EMPTIED = NoiseConfig(mask_ratio=1.0)


def fit_depth_prior(
    model: LocalizationModel, cache: Cache, indices: np.ndarray, space: TargetSpace
) -> float | None:
    """Fit ``model.depth_head``'s prior on the samples ``indices`` of ``cache`` (targets in ``space``).

    Sets the depth encoder's ``stats_norm`` to the channel means' statistics and the prior to the least-squares
    solution; returns the fit's RMSE in standardised units, or ``None`` where the model has no prior.
    """
    head = getattr(model, "depth_head", None)
    if not isinstance(head, DepthHead) or head.prior is None:
        return None
    seen = indices[cache.column("n_points")[indices] > 0]
    if len(seen) == 0:
        raise ValueError(f"{cache.root}: no training sample has a LiDAR point to fit the depth prior on")
    stats = torch.cat(
        [
            geo_channel_means(torch.from_numpy(cache.read(seen[i : i + CHUNK], ("geo",))["geo"]).float())
            for i in range(0, len(seen), CHUNK)
        ]
    ).double()  # (N, C)
    norm = model.depth_encoder.stats_norm
    norm.start_from(stats)
    with torch.no_grad():
        s = (stats - norm.mean.double()) / norm.var.double().sqrt().clamp(min=norm.min_std)
        y = space.encode(
            torch.as_tensor(cache.target[seen], dtype=torch.float64),
            torch.as_tensor(cache.column("bbox")[seen], dtype=torch.float64),
        )  # (N, 3) standardised
        design = torch.cat([s, torch.ones(len(s), 1, dtype=torch.float64)], dim=1)  # (N, C + 1)
        solution = torch.linalg.lstsq(design, y, driver="gelsd").solution  # (C + 1, 3)
        head.prior.weight.copy_(solution[:-1].T)
        head.prior.bias.copy_(solution[-1])
        rmse = float((design @ solution - y).square().mean().sqrt())
    log.info("depth prior: least squares on %d training samples, RMSE %.4f (standardised)", len(seen), rmse)
    return rmse


def fit_box_prior(
    model: LocalizationModel, cache: Cache, indices: np.ndarray, space: TargetSpace
) -> float | None:
    """Fit ``model.image_head``'s box prior on the samples ``indices`` of ``cache`` (targets in ``space``): the
    line, and in a ``ray`` space the anchor, ``box_fit`` fitted on the same samples (``BoxPrior.ranged``); returns
    the line's RMSE in standardised units, or ``None`` where the model has no box prior."""
    head = getattr(model, "image_head", None)
    if not isinstance(head, ImageHead) or head.prior is None:
        return None
    if len(indices) < 3:
        raise ValueError(f"{cache.root}: {len(indices)} training samples; the box prior needs at least 3")
    bbox = torch.as_tensor(cache.column("bbox")[indices], dtype=torch.float64)  # (N, 8)
    f = box_size_features(bbox)  # (N, 2)
    mean, std = f.mean(dim=0), f.std(dim=0).clamp(min=1e-6)
    y = space.encode(torch.as_tensor(cache.target[indices], dtype=torch.float64), bbox)  # (N, 3) standardised
    design = torch.cat([(f - mean) / std, torch.ones(len(f), 1, dtype=torch.float64)], dim=1)  # (N, 3)
    solution = torch.linalg.lstsq(design, y, driver="gelsd").solution  # (3, 3)
    prior = head.prior
    with torch.no_grad():
        prior.mean.copy_(mean)
        prior.std.copy_(std)
        prior.weight.copy_(solution[:-1].T)
        prior.bias.copy_(solution[-1])
        if space.kind == "ray":  # box_fit there is (0, 0, z): no lateral offset from the box's ray
            camera = cache.rectified_left
            a, b = BoxFit(camera, cache.rect_from_lidar).fit(bbox.numpy(), cache.target[indices]).coef
            # box_fit reads the size in pixels: log s_px = log s + log sqrt(width * height)
            prior.range_coef.copy_(torch.tensor([a + 0.5 * b * np.log(camera.width * camera.height), b]))
            m, sd = space.mean, space.std  # the anchor standardised as the targets are
            prior.range_map.copy_(
                torch.tensor([[-m[0] / sd[0], 0.0], [-m[1] / sd[1], 0.0], [-m[2] / sd[2], 1 / sd[2]]])
            )
            prior.ranged.fill_(True)
    rmse = float((design @ solution - y).square().mean().sqrt())
    log.info("box prior: least squares on %d training samples, RMSE %.4f (standardised)", len(indices), rmse)
    return rmse


def fit_image_trust(
    model: LocalizationModel, cache: Cache, indices: np.ndarray, space: TargetSpace
) -> list[float] | None:
    """Set ``model.image_head.prior.trust`` to the per-axis least-squares scale of the image branch's departure
    from its anchor (``box_fit``, or the line: :meth:`~prinet.models.heads.BoxPrior.anchor`) on the samples
    ``indices`` (every validation sample, clean), clamped to [0, 1]; returns it, or ``None`` where the model has
    no box prior. The image estimate is ``anchor + trust * (full - anchor)``: 0 keeps the closed form alone, 1
    the network's full estimate (as trained)."""
    head = getattr(model, "image_head", None)
    if not isinstance(head, ImageHead) or head.prior is None:
        return None
    prior = head.prior

    def parts(batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        anchor = prior.anchor(batch.bbox)
        return anchor, model.encode(batch).y_img - anchor

    trust = _fit_trust(model, cache, indices, space, prior.trust, parts, "the image head's trust")
    log.info("image trust: %s on %d validation samples", [round(t, 3) for t in trust], len(indices))
    return trust


def fit_residual_trust(
    model: LocalizationModel, cache: Cache, indices: np.ndarray, space: TargetSpace
) -> list[float] | None:
    """Set PRI-Net's switch's ``regressor.trust`` to the per-axis least-squares scale of the residual on the
    samples ``indices`` (every validation sample) with their depth views emptied (:data:`EMPTIED`: the switch
    then answers each with its image estimate plus the residual), clamped to [0, 1]; returns it, or ``None``
    where the model is not a switch (``ModelConfig.empty_fallback``). The answer on an empty view is
    ``y^c + trust * residual``: 0 keeps the image estimate alone. On held-out flights the residual, trained on the
    few training views without a point, moved the image estimate more than it corrected it, and the validation
    views without a point (20-54) were too few to tell (docs/accuracy.md, "Regimes")."""
    if not getattr(model, "fallback", False):
        return None

    def parts(batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
        latent = model.encode(batch)
        return latent.base, model.residual(latent)

    trust = _fit_trust(
        model, cache, indices, space, model.regressor.trust, parts, "the residual's trust", noise=EMPTIED
    )
    log.info(
        "residual trust: %s on %d validation samples, emptied", [round(t, 3) for t in trust], len(indices)
    )
    return trust


def _fit_trust(
    model: LocalizationModel,
    cache: Cache,
    indices: np.ndarray,
    space: TargetSpace,
    trust: torch.Tensor,
    parts: Callable[[Batch], tuple[torch.Tensor, torch.Tensor]],
    what: str,
    noise: NoiseConfig = NO_NOISE,
) -> list[float]:
    """Set the buffer ``trust`` (3,) to ``argmin_s ||y - (base + s * correction)||^2`` per axis, clamped to
    [0, 1], over the samples ``indices`` read under ``noise`` (``parts(batch)`` gives base and correction at full
    trust, standardised like the targets ``y``); returns it."""
    if len(indices) == 0:
        raise ValueError(f"{cache.root}: no validation sample to fit {what} on")
    was_training = model.training
    model.eval()
    trust.fill_(1.0)
    num, den = torch.zeros(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
    loader = torch.utils.data.DataLoader(
        CacheDataset(cache, indices, noise=noise), batch_size=64, collate_fn=collate_batches
    )
    with torch.inference_mode():
        for batch in loader:
            base, correction = (t.double() for t in parts(batch))  # (B, 3) each
            y = space.encode(batch.target.double(), batch.bbox.double())  # (B, 3) standardised
            num += (correction * (y - base)).sum(dim=0)
            den += correction.square().sum(dim=0)
    fitted = (num / den.clamp(min=1e-12)).clamp(0.0, 1.0)
    trust.copy_(fitted.float())
    model.train(was_training)
    return [float(t) for t in fitted]
