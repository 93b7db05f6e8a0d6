"""``ModelConfig``: what a model variant is built from.

Its input sizes (``crop_hw``, ``depth_hw``, ``geo_channels``, ``max_points``) are those of the cache it
trains on (:meth:`ModelConfig.at_sizes`); the ``quick`` / ``paper`` profiles live in :mod:`prinet.profiles`.
Training options (learning rates, loss weights, beta) belong to the training config, not here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from prinet.fields import InputSizes


@dataclass(frozen=True)
class ModelConfig:
    """Architecture and input-size settings shared by every registered variant.

    - ``variant``: registry name (``None`` until :func:`prinet.models.build_model` records it).
    - ``latent_dim``: k, the width of the bottleneck latent z (paper: 32; Table II sweeps 8..64).
    - ``pretrained``: ResNet18 weights: ``None`` (random), ``"imagenet"`` (torchvision) or a state-dict path.
    - ``siamese``: one ResNet18 shared by the left and right crops (``False``: one per view).
    - ``geo_channels``: C of the geometric tensor (depth stem input; default 5, see DESIGN.md).
    - ``crop_hw``: (H, W) of the image crops; ``depth_hw``: (H, W) of the geometric tensor.
    - ``max_points``: P, the padded number of ROI-frustum points (point-cloud baseline).
    - ``point_scale_m``: metres per unit of PointNet input (coordinates are divided by it).
    - ``image_dropout`` / ``depth_dropout``: Table I's Drop(0.3) in the stereo encoder, and the dropout of
      the depth (or point) encoder: Table I's Drop(0.2) in the ``paper`` profile, 0 by default, because
      before the nonlinear depth head it biases the eval-mode depth by about 0.25 m within a CPU step budget
      (docs/accuracy.md).
    - ``stereo_box``: the stereo encoder's box MLP also reads the disparity of the left and right detector
      boxes (``Batch.box_px``), so ``8 + 1 -> 64 -> 128``. Not in the paper: its per-view crops and left-only
      box drop the image branch's one depth cue beside the box size. On by default (Image Only 2.13 -> 1.31 m
      on the quick data, docs/accuracy.md), off in the ``paper`` profile (Table I).
    - ``geo_stats``: the depth encoder's ``fc`` also reads the per-channel means of the geometric tensor over
      its nonzero pixels (:func:`prinet.models.encoders.geo_channel_means`), so ``512 + C -> 128``. Not in the
      paper; on by default (docs/accuracy.md), off in the ``paper`` profile (Table I).
    - ``depth_prior``: the depth head adds a linear map of those channel means (``DepthHead``; ``3 C + 3``
      parameters), set before training to the least-squares fit of the training targets on them
      (:func:`prinet.train.prior.fit_depth_prior`). Needs ``geo_stats``. Not in the paper; on by default
      (Depth Only 0.185 -> 0.077 m over 3 seeds on the quick data, docs/accuracy.md), off in the ``paper``
      profile.
    - ``gated_base``: ``prinet``, ``prinet_mlp`` and ``prinet_pointnet`` add their residual to a learned
      per-axis mix of y^c and y^l (``PRINet(base="gated")``, as ``prinet_gated`` always does; ``Linear_128->3``,
      387 parameters) instead of to y^c alone (eq. (11)). Not in the paper; on by default, because with
      ``depth_prior`` the depth estimate's precision lives in y^l, which eq. (11)'s residual never reads
      (seed 1: PRI-Net 1.25 m with it, 0.13 m gated; docs/accuracy.md); off in the ``paper`` profile.
    - ``empty_fallback``: a model knows whether its depth view holds a LiDAR point (``Batch.n_points``; 0: none in
      the view, or all dropped by signal loss) and switches on it. ``prinet`` / ``prinet_mlp`` /
      ``prinet_pointnet`` (with ``gated_base``) answer y^l, the depth branch's estimate, where the view holds a
      point, and y^c plus the residual where it does not (``PRINet(base="switch")``: the learned gate of
      ``gated_base`` is not built; ``prinet_gated`` keeps it); the server takes the flag from the wire. Depth
      Only answers the training mean along the box's ray (0 in the standardised target space) on an empty view
      instead of what its head makes of it (12-15 m off on held-out flights). Not in the paper (its data has no empty views); on by default (docs/accuracy.md, "Regimes"),
      off in the ``paper`` profile.
    - ``box_prior``: the image head adds a fixed linear map of the box's size features ``[1/s, log s]``
      (``s`` the geometric mean of the box's normalised width and height), set before training to the
      least-squares fit of the training targets on them (:func:`prinet.train.prior.fit_box_prior`): the
      closed form ``box_fit`` draws, which the network then corrects; after training its answer is shrunk
      towards ``box_fit`` itself as far as the validation flights ask (``BoxPrior.trust``). The head is then
      computed on the edge for Image Only too (the server needs the box size it does not receive). Not in the
      paper; on by default, off in the ``paper`` profile.
    - ``classes``: the drone class ids (the cache's ``class_id`` labels, in the order of the class head's
      outputs) of the class head :meth:`~prinet.models.network.LocalizationModel.classify` reads from the
      latent z (``Linear->64 -> ReLU -> Linear_64->C``), so the server classifies from what the edge sends
      anyway. ``()`` (default): no class head. Training sets it from the cache's labels where
      ``TrainConfig.class_steps`` > 0 and fits the head after the position training (:mod:`prinet.train.class_head`);
      MMAUD does not publish its id order, so a run keeps the list it learned.
    - ``class_cue``: with ``classes``, PRI-Net's z carries 6 values after the bottleneck's k: the box's size
      features, the depth branch's estimate y^l (zero where the depth view is empty) and the seen flag, the
      physical size (box size times depth) that the class head reads alone; the regressor reads the first k.
      Measured on held-out flights, a head on the bottleneck's z (or on the branch features) overfits the
      training flights: 50-62 % per frame against 82 % on the cue (docs/accuracy.md, "Classification").
      Not in the paper; on by default (6 more values on the wire).
    - ``fill_black``: the stereo encoder fills the pixels of its ROI crops that are black in every channel with
      the crop's mean colour before the ResNet (:func:`prinet.models.encoders.fill_black`; not the masked full
      image, whose black is its input). Table II's occlusion squares are such pixels; the network never saw
      one in training: on the demo's test flights one 40-px square took Image Only from 1.40 to 3.20 m, and PRI-Net
      on the views the signal loss emptied from 1.5 to 3.6 m (docs/accuracy.md, "Regimes"). No parameters;
      a crop without a black pixel is read exactly as without it. Not in the paper; on by default, off in the
      ``paper`` profile.
    """

    variant: str | None = None
    latent_dim: int = 32
    pretrained: str | None = None
    siamese: bool = True
    geo_channels: int = 5
    crop_hw: tuple[int, int] = (224, 224)
    depth_hw: tuple[int, int] = (224, 224)
    max_points: int = 512
    point_scale_m: float = 10.0
    image_dropout: float = 0.3
    depth_dropout: float = 0.0
    stereo_box: bool = True
    geo_stats: bool = True
    depth_prior: bool = True
    gated_base: bool = True
    empty_fallback: bool = True
    box_prior: bool = True
    classes: tuple[int, ...] = ()
    class_cue: bool = True
    fill_black: bool = True

    def __post_init__(self) -> None:
        if self.latent_dim < 1:
            raise ValueError(f"ModelConfig.latent_dim: expected >= 1, found {self.latent_dim}")
        if self.geo_channels < 1:
            raise ValueError(f"ModelConfig.geo_channels: expected >= 1, found {self.geo_channels}")
        for name in ("crop_hw", "depth_hw"):
            hw = getattr(self, name)
            if len(hw) != 2 or min(hw) < 32:
                raise ValueError(
                    f"ModelConfig.{name}: expected (H, W) with H, W >= 32 (ResNet18), found {hw}"
                )
        if self.depth_prior and not self.geo_stats:
            raise ValueError("ModelConfig.depth_prior: needs geo_stats (the prior reads its channel means)")
        if len(set(self.classes)) != len(self.classes) or any(c < 0 for c in self.classes):
            raise ValueError(f"ModelConfig.classes: expected distinct class ids >= 0, found {self.classes}")
        if self.max_points < 1:
            raise ValueError(f"ModelConfig.max_points: expected >= 1, found {self.max_points}")
        for name in ("image_dropout", "depth_dropout"):
            p = getattr(self, name)
            if not 0.0 <= p < 1.0:
                raise ValueError(f"ModelConfig.{name}: expected a probability in [0, 1), found {p}")

    @property
    def input_sizes(self) -> InputSizes:
        return InputSizes(tuple(self.crop_hw), tuple(self.depth_hw), self.geo_channels, self.max_points)

    def at_sizes(self, sizes: InputSizes) -> ModelConfig:
        """This config with the input sizes of a cache (see :class:`prinet.fields.InputSizes`)."""
        return dataclasses.replace(
            self,
            crop_hw=sizes.crop_hw,
            depth_hw=sizes.depth_hw,
            geo_channels=sizes.geo_channels,
            max_points=sizes.max_points,
        )


#: Table I exactly at 224 x 224: its Drop(0.2) (the default is 0), the left box vector alone (no ``stereo_box``),
#: the depth head on the ResNet feature alone (no ``geo_stats``, no ``depth_prior``), eq. (11)'s image base (no
#: ``gated_base``, no ``empty_fallback``) and no ``box_prior``: the ``paper`` profile's model, and what
#: :func:`prinet.models.build_model` builds when given no config (22,912,284 parameters for ``prinet``).
TABLE_I = ModelConfig(
    latent_dim=32,
    depth_dropout=0.2,
    stereo_box=False,
    geo_stats=False,
    depth_prior=False,
    gated_base=False,
    empty_fallback=False,
    box_prior=False,
    fill_black=False,
)
