"""Image and depth feature extractors: Table I rows "Stereo Encoder", "Depth Stem", "Depth Encoder".

Both map their modality to a ``d = 128`` feature (``x^c`` and ``x^l`` of section IV-A). Submodule names
are stable (``backbone``, ``backbone_right``, ``bbox_mlp``, ``fc1``, ``fc2``, ``stem``, ``fc``) so a state
dict prefix such as ``image_encoder.`` copies between variants that share an encoder.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from prinet.models.backbone import FEATURE_DIM, IMAGENET_MEAN, IMAGENET_STD, resnet18_backbone

D_FEATURE = 128
"""``d``: width of the per-modality features x^c and x^l (Table I)."""

BBOX_DIM = 8
"""Length of the box vector b of eq. (6)."""


def box_disparity(box_px: Tensor) -> Tensor:
    """Horizontal disparity of the left and right detector boxes' centres, in rectified pixels.

    Rectified views share image rows, so a UAV at depth z appears ``f * baseline / z`` pixels further left
    in the right view than in the left; the per-view ROI crops and the left-only box vector b of eq. (6) do
    not carry this (each crop is centred on its own box). Shapes: box_px (B, 2, 4) ``[u0, v0, u1, v1]``
    per view (left, right) -> (B, 1).
    """
    centre_u = (box_px[:, :, 0] + box_px[:, :, 2]) / 2  # (B, 2)
    return centre_u[:, :1] - centre_u[:, 1:]  # (B, 1)


class ImageEncoder(nn.Module):
    """Image feature ``x^c`` (Table I "Stereo Encoder").

    ``ReLU([RN18(I_L), RN18(I_R), MLP_8->64->128(b)] -> Linear_1152->256) -> Drop(0.3) -> Linear_256->128 -> ReLU``.
    ``views=1`` (one image, e.g. the masked full image) and ``use_bbox=False`` (ROI crops only) give the
    other input strategies of section V-B; only the width of ``fc1``'s input changes
    (``512 * views + 128 * use_bbox``). Images arrive in [0, 1]; ImageNet mean/std is applied here, so an
    exported graph takes raw [0, 1] crops. ``siamese=True`` shares one ResNet18 between the two views.
    ``stereo_box=True`` (not in the paper) appends the boxes' stereo disparity (:func:`box_disparity`,
    pixels) to b, so the box MLP is ``9 -> 64 -> 128``. ``fill_black=True`` (not in the paper) fills the
    missing pixels of each view first (:func:`fill_black`).

    Shapes: left, right (B, 3, H, W), bbox (B, 8), box_px (B, 2, 4) -> (B, 128)
    """

    def __init__(
        self,
        views: int = 2,
        use_bbox: bool = True,
        siamese: bool = True,
        pretrained: str | None = None,
        dropout: float = 0.3,
        stereo_box: bool = False,
        fill_black: bool = False,
    ) -> None:
        super().__init__()
        if views not in (1, 2):
            raise ValueError(f"ImageEncoder views: expected 1 or 2, found {views}")
        if stereo_box and not (use_bbox and views == 2):
            raise ValueError("ImageEncoder stereo_box: needs the box vector and both views")
        self.views, self.stereo_box, self.fill_black = views, stereo_box, fill_black
        self.backbone = resnet18_backbone(pretrained)
        self.backbone_right = resnet18_backbone(pretrained) if views == 2 and not siamese else None
        self.bbox_mlp = (
            nn.Sequential(nn.Linear(BBOX_DIM + stereo_box, 64), nn.ReLU(inplace=True), nn.Linear(64, 128))
            if use_bbox
            else None
        )
        in_dim = FEATURE_DIM * views + (128 if use_bbox else 0)
        self.fc1 = nn.Linear(in_dim, 256)
        self.drop = nn.Dropout(dropout)
        self.fc2 = nn.Linear(256, D_FEATURE)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(
        self,
        left: Tensor,
        right: Tensor | None = None,
        bbox: Tensor | None = None,
        box_px: Tensor | None = None,
    ) -> Tensor:
        B = left.shape[0]
        if self.views == 1:
            feats = [self.backbone(self._normalise(left))]  # (B, 512)
        elif self.backbone_right is None:
            # Siamese: both views through the shared ResNet in one call.
            both = self.backbone(self._normalise(torch.cat([left, right], dim=0)))  # (2B, 512)
            feats = [both[:B], both[B:]]
        else:
            feats = [self.backbone(self._normalise(left)), self.backbone_right(self._normalise(right))]
        if self.bbox_mlp is not None:
            if self.stereo_box:
                bbox = torch.cat([bbox, box_disparity(box_px)], dim=1)  # (B, 9)
            feats.append(self.bbox_mlp(bbox))  # (B, 128)
        x = torch.cat(feats, dim=1)  # (B, 1152) for stereo + box
        x = self.drop(F.relu(self.fc1(x)))
        return F.relu(self.fc2(x))  # (B, 128)

    def _normalise(self, images: Tensor) -> Tensor:
        if self.fill_black:
            images = fill_black(images)
        return (images - self.mean) / self.std


def fill_black(images: Tensor) -> Tensor:
    """The crops with their missing pixels filled: a pixel black in every channel (a camera's 8-bit image is never
    exactly 0, 0, 0 on this rig's sky; Table II's occlusion squares and a rectified view's border are) takes the
    mean colour of the rest of its crop, so that the encoder reads a crop it knows instead of a black patch it
    never saw in training. On the demo's test flights one 40-px square (3 % of the crop) took Image Only from 1.40 to
    3.20 m; filled, 1.56 (docs/accuracy.md, "Regimes"). A crop without a black pixel is returned unchanged.
    Shapes: (B, 3, H, W) in [0, 1] -> (B, 3, H, W)"""
    missing = images.amax(dim=1, keepdim=True) == 0  # (B, 1, H, W)
    present = (~missing).to(images.dtype)
    count = present.sum(dim=(2, 3), keepdim=True).clamp(min=1.0)  # (B, 1, 1, 1)
    mean = (images * present).sum(dim=(2, 3), keepdim=True) / count  # (B, 3, 1, 1)
    return torch.where(missing, mean, images)


class DepthStem(nn.Module):
    """Maps the C-channel geometric tensor to the 3 channels a ResNet expects (Table I "Depth Stem").

    ``ReLU(BN(Conv_C->16 3x3)) -> ReLU(BN(Conv_16->32 3x3)) -> Conv_32->3 1x1``; the 3x3 convolutions are
    padded (resolution kept) and carry no bias (the BatchNorm that follows has one); the 1x1 has a bias.

    Shapes: (B, C, H, W) -> (B, 3, H, W)
    """

    def __init__(self, in_channels: int = 5) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.conv1 = nn.Conv2d(in_channels, 16, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(16)
        self.conv2 = nn.Conv2d(16, 32, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(32)
        self.conv3 = nn.Conv2d(32, 3, 1)

    def forward(self, geo: Tensor) -> Tensor:
        x = F.relu(self.bn1(self.conv1(geo)))
        x = F.relu(self.bn2(self.conv2(x)))
        return self.conv3(x)


def geo_channel_means(geo: Tensor) -> Tensor:
    """Per channel, the mean of the geometric tensor over the pixels where that channel is nonzero (0 if none).

    For the ``depth`` channel this is the mean splatted depth over the covered pixels (with a splat radius that
    covers the view, the nearest point's depth), for ``sparse_depth`` the mean depth of the LiDAR hits, for
    ``u``, ``v`` the view's mean position. Shapes: (B, C, H, W) -> (B, C)
    """
    covered = (geo != 0).sum(dim=(2, 3)).clamp(min=1)
    return geo.sum(dim=(2, 3)) / covered


class RunningStandardise(nn.Module):
    """``(x - mean) / max(std, min_std)`` per feature, with ``mean`` and ``std`` those of every training sample
    seen so far (Chan's pooled update of a running count, mean and variance), not of the current batch.

    Unlike batch norm, a sample is standardised the same way in training and in evaluation: the network can
    learn a value's absolute level (batch norm subtracts each batch's own mean in training, so a depth of
    20 m means something else in every batch, and only in evaluation what it is). ``min_std`` keeps a feature
    that is (nearly) constant in training, such as the hit flag's mean, from being divided by ~0. Parameter-free;
    ``count``, ``mean``, ``var`` are buffers (saved, copied, and frozen with the module in ``eval()``).

    Shapes: (B, C) -> (B, C)
    """

    def __init__(self, n: int, min_std: float = 0.05) -> None:
        super().__init__()
        self.min_std = min_std
        self.register_buffer("count", torch.zeros((), dtype=torch.long))
        self.register_buffer("mean", torch.zeros(n))
        self.register_buffer("var", torch.ones(n))

    def forward(self, x: Tensor) -> Tensor:
        if self.training:
            self._update(x.detach())
        return (x - self.mean) / self.var.sqrt().clamp(min=self.min_std)

    def _update(self, x: Tensor) -> None:
        n_a, n_b = self.count.item(), len(x)
        if n_b == 0:
            return
        if n_a == 0:  # the initial (0, 1) are placeholders, not a sample
            self.start_from(x)
            return
        mean_b, var_b = x.mean(dim=0), x.var(dim=0, unbiased=False)
        n = n_a + n_b
        delta = mean_b - self.mean
        self.mean.add_(delta * (n_b / n))
        self.var.copy_((self.var * n_a + var_b * n_b + delta.square() * (n_a * n_b / n)) / n)
        self.count.fill_(n)

    @torch.no_grad()
    def start_from(self, x: Tensor) -> None:
        """Forget what was seen and take the statistics of ``x`` (B, C) alone (any float dtype)."""
        self.count.fill_(len(x))
        self.mean.copy_(x.mean(dim=0))
        self.var.copy_(x.var(dim=0, unbiased=False))


class DepthEncoder(nn.Module):
    """Depth feature ``x^l`` from the geometric tensor (Table I "Depth Encoder").

    ``ReLU(Stem_C->3 -> RN18 conv1..layer4 -> AvgPool -> Linear_512->128) -> Drop(0.2)``.
    ``geo_stats=True`` (not in the paper) also hands ``fc`` the per-channel means of the geometric tensor
    (:func:`geo_channel_means`; the depth channels arrive as depth / 100 m, a metre is 0.01), standardised
    with the training set's running statistics (``stats_norm``, :class:`RunningStandardise`), so
    ``Linear_(512+C)->128``: the depth level reaches the head in one linear map instead of through 18 layers
    of batch-normalised convolutions.

    Shapes: (B, C, H, W) -> (B, 128)
    """

    def __init__(
        self,
        in_channels: int = 5,
        pretrained: str | None = None,
        dropout: float = 0.2,
        geo_stats: bool = False,
    ) -> None:
        super().__init__()
        self.stem = DepthStem(in_channels)
        self.stats_norm = RunningStandardise(in_channels) if geo_stats else None
        self.backbone = resnet18_backbone(pretrained)
        self.fc = nn.Linear(FEATURE_DIM + in_channels * geo_stats, D_FEATURE)
        self.drop = nn.Dropout(dropout)

    def forward(self, geo: Tensor) -> Tensor:
        return self.features(geo)[0]

    def features(self, geo: Tensor) -> tuple[Tensor, Tensor | None]:
        """``x^l`` and the standardised channel means it read (``None`` without ``geo_stats``), for a depth
        head with a prior (:class:`prinet.models.heads.DepthHead`). Shapes: -> (B, 128), (B, C)"""
        x = self.backbone(self.stem(geo))  # (B, 512)
        stats = None
        if self.stats_norm is not None:
            stats = self.stats_norm(geo_channel_means(geo))  # (B, C)
            x = torch.cat([x, stats], dim=1)  # (B, 512 + C)
        return self.drop(F.relu(self.fc(x))), stats  # (B, 128)
