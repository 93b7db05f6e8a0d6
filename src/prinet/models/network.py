"""The localization model contract (``encode`` + ``regress``) and PRI-Net; the baselines of section V are in
:mod:`prinet.models.baselines`.

``encode(batch) -> Latent`` runs on the edge device and ``regress(latent) -> (B, 3)`` on the server;
``regress`` reads only ``latent.z`` and ``latent.y_img``, so those two are all that crosses the wire.
The other ``Latent`` fields exist for the training losses (eq. (12) auxiliary terms, eq. (15) KL).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor, nn

from prinet.models.batch import Batch
from prinet.models.bottleneck import DeterministicBottleneck, VariationalBottleneck, kl_divergence
from prinet.models.config import ModelConfig
from prinet.models.encoders import D_FEATURE, DepthEncoder, ImageEncoder
from prinet.models.fusion import ResidualAttentionFusion
from prinet.models.heads import DepthHead, ImageHead, MLPHead, ResidualRegressor, box_size_features
from prinet.models.pointnet import PointNetEncoder

ImageStrategy = Literal["roi_bbox", "roi", "masked_full"]


@dataclass(frozen=True)
class Stage1Role:
    """A branch a fusion model can take from a single-modality run (section V-A's two-stage training).

    ``variant`` is the registered variant that trains it alone; ``prefixes`` the state-dict keys copied
    (its encoder and head); ``encoder`` the prefix of the part that fine-tunes at ``lr_encoder``.
    """

    variant: str
    prefixes: tuple[str, ...]

    @property
    def encoder(self) -> str:
        return self.prefixes[0]


#: The stage-1 roles, by name. A variant names the roles it takes at registration (``register(stage1=...)``).
STAGE1_ROLES = {
    "image": Stage1Role("image_only", ("image_encoder.", "image_head.")),
    "depth": Stage1Role("depth_only", ("depth_encoder.", "depth_head.")),
}
#: The Latent estimates that can carry an auxiliary loss (eq. (12)): ``img`` is y^c, ``depth`` is y^l.
AUXILIARY_LOSSES = ("img", "depth")
GATE_BIAS_INIT = 3.0  # prinet_gated's base gate starts at sigmoid(3) = 0.95 towards y^l
#: The :class:`~prinet.models.heads.BoxPrior` buffers a stage-1 state dict may lack (written before they existed).
LATER_PRIOR_BUFFERS = tuple(f".prior.{name}" for name in ("trust", "ranged", "range_coef", "range_map"))
#: What ``ModelConfig.class_cue`` appends to PRI-Net's z: the box's 2 size features, y^l (3), the seen flag.
CLASS_CUE_DIM = 6
#: The switch's residual output layer starts this small (not zero, so that its first layer gets a gradient).
RESIDUAL_INIT_STD = 1e-3


@dataclass
class Latent:
    """What ``encode`` produces.

    - ``z``: the transmitted latent (k-dim for the bottleneck variants, k + 6 with the class cue of
      ``ModelConfig.class_cue``, the 128-d feature for the single-modality baselines, the 256-d concatenation
      for Simple Concat; see ``model.latent_dim``).
    - ``y_img``: the image base estimate y^c = H_c(x^c) of eq. (11); ``None`` for Depth Only (no image branch).
    - ``mu``, ``logvar``: posterior parameters (VIB variants only, else ``None``).
    - ``y_depth``: the auxiliary depth-branch estimate y^l (variants with a depth/point branch).
    - ``kl``: per-sample KL of eq. (15), 1/2 included, beta not applied (VIB variants only, else ``None``).
    - ``y_base``: the base estimate the residual is added to, where it is not ``y_img`` (the gated-base
      variant's mix of ``y_img`` and ``y_depth``); read it through :attr:`base`.
    - ``seen``: whether each sample's depth view holds a LiDAR point (``ModelConfig.empty_fallback``; ``None``
      where the model does not ask). ``regress`` reads it (the wire carries it as the frame's ``empty`` flag).

    Shapes: z (B, latent_dim); y_img, y_depth, y_base (B, 3); mu, logvar (B, k); kl (B,); seen (B,) bool
    """

    z: Tensor
    y_img: Tensor | None
    mu: Tensor | None = None
    logvar: Tensor | None = None
    y_depth: Tensor | None = None
    kl: Tensor | None = None
    y_base: Tensor | None = None
    seen: Tensor | None = None

    @property
    def base(self) -> Tensor | None:
        """The estimate the server adds its residual to: ``y_base``, else ``y_img`` (eq. (11))."""
        return self.y_img if self.y_base is None else self.y_base


class LocalizationModel(nn.Module):
    """Common interface: ``encode``, ``regress``, ``forward = regress . encode``, parameter groups.

    ``input_fields`` names the ``Batch`` fields the variant reads (a loader may skip the rest).
    ``stage1_roles`` (keys of :data:`STAGE1_ROLES`) and ``auxiliary_losses`` (of :data:`AUXILIARY_LOSSES`) are
    what its registration declares; :func:`prinet.models.build_model` sets them, and training reads them
    instead of the model's type or parameter names.
    """

    ENCODER_PREFIXES = tuple(role.encoder for role in STAGE1_ROLES.values())
    input_fields: tuple[str, ...] = ()
    stage1_roles: tuple[str, ...] = ()
    auxiliary_losses: tuple[str, ...] = ()
    latent_dim: int

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.class_head: MLPHead | None = None  # built by add_class_head, once latent_dim is known

    def add_class_head(self) -> None:
        """Build the class head for ``cfg.classes`` (:func:`prinet.models.build_model` calls it)."""
        if self.cfg.classes:
            self.class_head = MLPHead(self.class_input_dim, out=len(self.cfg.classes))

    @property
    def class_input_dim(self) -> int:
        """The width of :meth:`class_input`: the whole latent, unless a variant reads part of it."""
        return self.latent_dim

    def class_input(self, latent: Latent) -> Tensor:
        """What the class head reads: the latent z the edge sends (detached: the class head trains on its own,
        over a trained model, :mod:`prinet.train.class_head`). Shapes: -> (B, class_input_dim)"""
        return latent.z.detach()

    def encode(self, batch: Batch) -> Latent:
        raise NotImplementedError

    def classify(self, latent: Latent) -> Tensor:
        """Class logits from the latent z alone (what the edge sends), in the order of ``cfg.classes``.
        Shapes: -> (B, C)"""
        if self.class_head is None:
            raise ValueError(f"model {self._name!r} has no class head (it was trained without classes)")
        return self.class_head(self.class_input(latent))

    def regress(self, latent: Latent) -> Tensor:
        raise NotImplementedError

    def forward(self, batch: Batch) -> Tensor:
        return self.regress(self.encode(batch))

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """``{"encoder": ..., "new": ...}``: the ResNet-based encoders vs everything else.

        Section V-A fine-tunes the encoders (taken from Image Only / Depth Only runs, see
        :meth:`load_submodules`) at 1e-5 and trains the new modules at 1e-4. The PointNet of the
        point-cloud baseline has no pretraining run, so it counts as new.
        """
        groups: dict[str, list[nn.Parameter]] = {"encoder": [], "new": []}
        for name, param in self.named_parameters():
            groups["encoder" if name.startswith(self.ENCODER_PREFIXES) else "new"].append(param)
        return groups

    def load_stage1(self, role: str, state: Mapping[str, Tensor]) -> list[str]:
        """Copy stage-1 role ``role``'s encoder and head from the state dict of its single-modality run;
        returns the copied keys (see :meth:`load_submodules`)."""
        if role not in STAGE1_ROLES:
            raise ValueError(f"stage-1 role {role!r}: unknown (known: {', '.join(STAGE1_ROLES)})")
        return self.load_submodules(state, STAGE1_ROLES[role].prefixes)

    def load_submodules(self, state: Mapping[str, Tensor], prefixes: tuple[str, ...]) -> list[str]:
        """Copy every parameter/buffer under ``prefixes`` (e.g. ``("image_encoder.", "image_head.")``) from a
        state dict of another variant; returns the copied keys. Missing keys or shape mismatches raise."""
        own = self.state_dict()
        keys = [k for k in own if k.startswith(prefixes)]
        if not keys:
            raise ValueError(f"load_submodules: this model has nothing under {prefixes}")
        # a buffer added since the source was written keeps this model's default (BoxPrior.trust: 1; its anchor:
        # the line)
        missing = [k for k in keys if k not in state and not k.endswith(LATER_PRIOR_BUFFERS)]
        keys = [k for k in keys if k in state]
        if missing:
            raise ValueError(
                f"load_submodules: source state dict lacks {len(missing)} keys, e.g. {missing[:3]}"
            )
        for k in keys:
            if state[k].shape != own[k].shape:
                raise ValueError(
                    f"load_submodules: {k}: expected shape {tuple(own[k].shape)}, found {tuple(state[k].shape)}"
                )
        self.load_state_dict({k: state[k] for k in keys}, strict=False)
        return keys

    @property
    def _name(self) -> str:
        return self.cfg.variant or type(self).__name__

    def _image_fields(self) -> tuple[str, ...]:
        """The stereo encoder's inputs: crops and box vector, and the boxes with ``cfg.stereo_box``."""
        return ("left", "right", "bbox") + (("box_px",) if self.cfg.stereo_box else ())

    def image_feature(self, batch: Batch) -> Tensor:
        """x^c of the stereo encoder (Table I) from ``batch`` (``batch.image_feature`` where the trainer reuses
        a frozen encoder's output). Shapes: -> (B, 128)"""
        if batch.image_feature is not None:
            return batch.image_feature
        return self.image_encoder(*(batch.require(name, self._name) for name in self._image_fields()))

    def _seen(self, batch: Batch) -> Tensor:
        """Whether each sample's depth view holds a LiDAR point (``n_points > 0``). Shapes: -> (B,) bool"""
        return batch.require("n_points", self._name) > 0

    def _geo(self, batch: Batch) -> Tensor:
        geo = batch.require("geo", self._name)
        if geo.shape[1] != self.cfg.geo_channels:
            raise ValueError(
                f"Batch.geo: model {self._name!r} expects {self.cfg.geo_channels} channels "
                f"(ModelConfig.geo_channels), found {geo.shape[1]}"
            )
        return geo


def stereo_encoder(cfg: ModelConfig) -> ImageEncoder:
    """The stereo encoder of the fused models (both ROI crops and the box vector) built from ``cfg``."""
    return ImageEncoder(
        2, True, cfg.siamese, cfg.pretrained, cfg.image_dropout, cfg.stereo_box, cfg.fill_black
    )


def depth_encoder(cfg: ModelConfig) -> DepthEncoder:
    """The depth encoder every geometric-tensor variant builds from ``cfg``."""
    return DepthEncoder(cfg.geo_channels, cfg.pretrained, cfg.depth_dropout, cfg.geo_stats)


def depth_head(cfg: ModelConfig) -> DepthHead:
    """The depth head on the depth encoder's ``x^l``: with the channel means' prior under ``cfg.depth_prior``."""
    return DepthHead(D_FEATURE, cfg.geo_channels if cfg.depth_prior else 0)


class PRINet(LocalizationModel):
    """Stereo encoder + depth branch, RAF, bottleneck, residual regression (Table I, section IV).

    ``depth_input="geo"`` reads the 3DPCS geometric tensor with the CNN depth encoder (PRI-Net);
    ``"points"`` reads the raw ROI-frustum points with a PointNet (the section V-C baseline).
    ``bottleneck="vib"`` is the VIB of eqs. (13)-(15); ``"mlp"`` the deterministic one of Table II.
    ``base="image"`` adds the residual to y^c as eq. (11) does; ``"gated"`` (not in the paper) adds it to
    ``y^c + g * (y^l - y^c)``, a per-axis gate ``g = sigmoid(Linear_128->3(x^n))`` on the fused feature, so
    the residual need not cancel the image branch's error where the depth branch already has the answer.
    ``"switch"`` (not in the paper; ``ModelConfig.empty_fallback``) lets the depth view's point count
    (``n_points``) decide instead of a gate: where the view holds a point the answer is y^l, the depth branch's
    estimate, untouched; where it holds none it is y^c plus the residual, which therefore trains on such views
    alone (empty, or emptied by point dropout). Measured on held-out flights, the learned gate kept 3-21 % of the
    image's metres-large error on every view with points and the residual added 0.05 m there (docs/accuracy.md,
    "Regimes"); with centimetre and metre accuracies this far apart, inverse-variance weighting is this switch.
    """

    def __init__(
        self,
        cfg: ModelConfig,
        depth_input: Literal["geo", "points"] = "geo",
        bottleneck: Literal["vib", "mlp"] = "vib",
        base: Literal["image", "gated", "switch"] = "image",
    ) -> None:
        super().__init__(cfg)
        if (
            depth_input not in ("geo", "points")
            or bottleneck not in ("vib", "mlp")
            or base not in ("image", "gated", "switch")
        ):
            raise ValueError(
                f"PRINet: expected depth_input in ['geo', 'points'], bottleneck in ['vib', 'mlp'] and base in "
                f"['image', 'gated', 'switch'], found {depth_input!r}, {bottleneck!r}, {base!r}"
            )
        self.fallback = base == "switch"
        self.class_cue = bool(cfg.classes) and cfg.class_cue
        # with the cue, z is the bottleneck's k values and the cue's 6 (what the edge sends)
        self.depth_input = depth_input
        self.latent_dim = cfg.latent_dim + (CLASS_CUE_DIM if self.class_cue else 0)
        reads_count = self.fallback or self.class_cue  # the depth view's point count: is it empty?
        self.input_fields = self._image_fields() + (
            (("geo", "n_points") if reads_count else ("geo",))
            if depth_input == "geo"
            else ("points", "n_points")
        )
        self.image_encoder = stereo_encoder(cfg)
        if depth_input == "geo":
            self.depth_encoder = depth_encoder(cfg)
        else:
            self.point_encoder = PointNetEncoder(cfg.point_scale_m, cfg.depth_dropout)
        self.image_head = ImageHead(box_prior=cfg.box_prior)
        self.depth_head = depth_head(cfg) if depth_input == "geo" else DepthHead(D_FEATURE)
        self.fusion = ResidualAttentionFusion()
        vib = bottleneck == "vib"
        self.bottleneck = (
            VariationalBottleneck(cfg.latent_dim) if vib else DeterministicBottleneck(cfg.latent_dim)
        )
        self.regressor = ResidualRegressor(cfg.latent_dim)
        if self.fallback:  # starts (nearly) at its image base; training keeps only what helps
            nn.init.normal_(self.regressor.residual.fc2.weight, std=RESIDUAL_INIT_STD)
            nn.init.zeros_(self.regressor.residual.fc2.bias)
        self.base_gate = None
        if base == "gated":  # starts at g = 0.95: trusting y^l, the better one where the LiDAR sees the drone
            self.base_gate = nn.Linear(D_FEATURE, 3)
            nn.init.constant_(self.base_gate.bias, GATE_BIAS_INIT)

    def encode(self, batch: Batch) -> Latent:
        req = self._name
        x_c = self.image_feature(batch)  # (B, 128)
        stats = None
        if self.depth_input == "geo":
            x_l, stats = self.depth_encoder.features(self._geo(batch))  # (B, 128), (B, C) or None
        else:
            x_l = self.point_encoder(batch.require("points", req), batch.require("n_points", req))
        y_img = self.image_head(x_c, batch.bbox)  # y^c = H_c(x^c), eq. (11)
        y_depth = self.depth_head(x_l, stats)  # auxiliary y^l, eq. (12)
        x_pre = self.fusion(x_c, x_l)  # eqs. (9)-(10) and the pre-branch
        y_base, seen = None, None
        # The branch estimates enter the base detached: their own terms of eq. (12) train them, so the fusion
        # loss on an empty depth view cannot pull the depth head (only the gate, and the residual).
        if self.fallback:  # y^l where the depth view holds a point, y^c where it has nothing to say
            seen = self._seen(batch)
            y_base = torch.where(seen.unsqueeze(1), y_depth.detach(), y_img.detach())
        elif self.base_gate is not None:
            y_c, y_l = y_img.detach(), y_depth.detach()
            y_base = y_c + torch.sigmoid(self.base_gate(x_pre)) * (y_l - y_c)
        mu = logvar = kl = None
        if isinstance(self.bottleneck, VariationalBottleneck):
            z, mu, logvar = self.bottleneck(x_pre)  # eqs. (13)-(14)
            kl = kl_divergence(mu, logvar)  # eq. (15)
        else:
            z = self.bottleneck(x_pre)
        if self.class_cue:
            z = torch.cat([z, self._cue(batch, y_depth)], dim=1)  # (B, k + 6)
        return Latent(z, y_img, mu, logvar, y_depth, kl, y_base, seen)

    @property
    def class_input_dim(self) -> int:
        return CLASS_CUE_DIM if self.class_cue else self.latent_dim

    def class_input(self, latent: Latent) -> Tensor:
        """With the cue, the class head reads it alone: the bottleneck's k values let it overfit (held-out
        flights: 62 % per frame on [z; cue] against 82 % on the cue, docs/accuracy.md "Classification")."""
        return latent.z[:, self.cfg.latent_dim :].detach() if self.class_cue else super().class_input(latent)

    def _cue(self, batch: Batch, y_depth: Tensor) -> Tensor:
        """``ModelConfig.class_cue``: the box's size features (standardised as the image head's box prior does
        them, where it has one), y^l (detached, 0 on an empty view) and the seen flag: the physical size, box
        size times depth, as the class head can read it. Shapes: -> (B, 6)"""
        bbox, prior = batch.require("bbox", self._name), self.image_head.prior
        f = box_size_features(bbox) if prior is None else prior.features(bbox)  # (B, 2)
        seen = self._seen(batch).unsqueeze(1).to(f.dtype)  # (B, 1)
        return torch.cat([f, y_depth.detach() * seen, seen], dim=1)

    def residual(self, latent: Latent) -> Tensor:
        """The regressor's correction ``trust * H_F(z)`` of the base, from the bottleneck's part of z (the class
        cue follows it). Shapes: -> (B, 3)"""
        return self.regressor.correction(latent.z[:, : self.cfg.latent_dim])

    def regress(self, latent: Latent) -> Tensor:
        if self.fallback and latent.seen is not None:  # the residual corrects the image base only
            return latent.base + self.residual(latent) * (~latent.seen).unsqueeze(1)
        return latent.base + self.residual(latent)  # eq. (11): y^c + H_F(z)
