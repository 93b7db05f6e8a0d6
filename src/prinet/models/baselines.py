"""The baselines of section V beside PRI-Net: Image Only, Depth Only and Simple Concat, each as ``encode`` +
``regress`` on :class:`~prinet.models.network.LocalizationModel` (the contract is documented there)."""

from __future__ import annotations

import torch
from torch import Tensor

from prinet.models.batch import Batch
from prinet.models.config import ModelConfig
from prinet.models.encoders import D_FEATURE, ImageEncoder
from prinet.models.heads import ImageHead, MLPHead
from prinet.models.network import (
    ImageStrategy,
    Latent,
    LocalizationModel,
    depth_encoder,
    depth_head,
    stereo_encoder,
)


class ImageOnly(LocalizationModel):
    """Image Only baseline: ``y = H_c(x^c)``; ``z`` is the 128-d image feature x^c (no bottleneck).

    ``strategy`` is the input of section V-B: ``roi_bbox`` (stereo crops + box vector, Table I's encoder),
    ``roi`` (stereo crops only) or ``masked_full`` (the masked full left image, one view, no box).
    """

    def __init__(self, cfg: ModelConfig, strategy: ImageStrategy = "roi_bbox") -> None:
        super().__init__(cfg)
        fields = {
            "roi_bbox": self._image_fields(),
            "roi": ("left", "right"),
            "masked_full": ("full_left",),
        }
        if strategy not in fields:
            raise ValueError(f"ImageOnly strategy: expected one of {list(fields)}, found {strategy!r}")
        self.strategy, self.latent_dim, self.input_fields = strategy, D_FEATURE, fields[strategy]
        views = 1 if strategy == "masked_full" else 2
        with_box = strategy == "roi_bbox"  # cfg.stereo_box extends the box vector: none, nothing to extend
        fill = cfg.fill_black and strategy != "masked_full"  # the masked image's black is its input
        self.image_encoder = ImageEncoder(
            views, with_box, cfg.siamese, cfg.pretrained, cfg.image_dropout, cfg.stereo_box and with_box, fill
        )
        self.image_head = ImageHead(box_prior=cfg.box_prior and with_box)

    def encode(self, batch: Batch) -> Latent:
        inputs = [batch.require(name, self._name) for name in self.input_fields]
        x_c = self.image_encoder(*inputs)  # (B, 128)
        return Latent(x_c, self.image_head(x_c, batch.bbox))

    def regress(self, latent: Latent) -> Tensor:
        if self.image_head.prior is not None:  # the head read the box size, which only the edge has
            return latent.y_img
        return self.image_head(latent.z)  # H_c(x^c)


class DepthOnly(LocalizationModel):
    """Depth Only baseline: ``y = y^l = H_l(x^l)`` from the geometric tensor; ``z = x^l`` (128-d), with
    ``depth_prior`` ``[x^l; s]`` (128 + C: the head's prior reads the channel means ``s`` too).

    Its ``Latent.y_img`` is ``None``: there is no image branch. With ``cfg.empty_fallback`` a sample whose depth
    view holds no point answers 0 in the standardised target space (the training mean along the box's ray):
    an empty view says nothing, and the calibrated sigma of that regime says how little that is.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.latent_dim = D_FEATURE + (cfg.geo_channels if cfg.depth_prior else 0)
        self.input_fields = ("geo", "n_points") if cfg.empty_fallback else ("geo",)
        self.depth_encoder = depth_encoder(cfg)
        self.depth_head = depth_head(cfg)

    def encode(self, batch: Batch) -> Latent:
        x_l, stats = self.depth_encoder.features(self._geo(batch))  # (B, 128), (B, C) or None
        z = x_l if self.depth_head.prior is None else torch.cat([x_l, stats], dim=1)
        seen = self._seen(batch) if self.cfg.empty_fallback else None
        return Latent(z, None, y_depth=self.regress(Latent(z, None, seen=seen)), seen=seen)

    def regress(self, latent: Latent) -> Tensor:
        if self.depth_head.prior is None:
            y = self.depth_head(latent.z)
        else:
            y = self.depth_head(latent.z[:, :D_FEATURE], latent.z[:, D_FEATURE:])
        return y if latent.seen is None else y * latent.seen.unsqueeze(1)


class SimpleConcat(LocalizationModel):
    """Simple Concat baseline: ``y = Linear_64->3(ReLU(Linear_256->64([x^c; x^l])))``.

    No gating, no residual on y^c, no bottleneck: ``z`` is the 256-d concatenation. The auxiliary image
    and depth heads are kept (same losses as PRI-Net), but the output does not use them.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        self.latent_dim, self.input_fields = 2 * D_FEATURE, self._image_fields() + ("geo",)
        self.image_encoder = stereo_encoder(cfg)
        self.depth_encoder = depth_encoder(cfg)
        self.image_head = ImageHead(box_prior=cfg.box_prior)
        self.depth_head = depth_head(cfg)
        self.regressor = MLPHead(2 * D_FEATURE)

    def encode(self, batch: Batch) -> Latent:
        x_c = self.image_feature(batch)
        x_l, stats = self.depth_encoder.features(self._geo(batch))
        x_f = torch.cat([x_c, x_l], dim=1)  # (B, 256)
        return Latent(x_f, self.image_head(x_c, batch.bbox), y_depth=self.depth_head(x_l, stats))

    def regress(self, latent: Latent) -> Tensor:
        return self.regressor(latent.z)
