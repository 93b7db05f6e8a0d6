"""``TrainConfig``: optimisation, loss weights, early stopping and split settings of one training run.

Model architecture lives in :class:`prinet.models.ModelConfig`; hardware (accelerator, devices, nodes,
strategy) in :class:`HardwareConfig`, which is recorded in a run but does not change its result on one device.
Both configs load strictly from YAML with :func:`prinet.config.load_yaml`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal

from prinet.data.splits import SplitConfig


@dataclass(frozen=True)
class LossConfig:
    """The objective of eq. (12) + (15): λ1..λ3, β, and ``mse`` or ``smooth_l1`` (``smooth_l1_beta`` its knee).

    :class:`TrainConfig` holds these fields flat (its YAML and every recorded run keep that layout), with their
    defaults, and hands them out as one config with :attr:`TrainConfig.objective`.
    """

    lambda_fusion: float
    lambda_img: float
    lambda_depth: float
    beta: float
    loss: Literal["mse", "smooth_l1"]
    smooth_l1_beta: float


@dataclass(frozen=True)
class TrainConfig:
    """Settings of one training run (paper section V-A where it says, documented choices where not).

    - ``lr_new`` / ``lr_encoder``: Adam learning rates of new modules and of encoders copied from stage-1
      (Image Only / Depth Only) runs; an encoder that was not copied trains at ``lr_new``.
    - ``weight_decay``: Adam's (L2) weight decay, 5e-4. ``batch_size``: 32.
    - ``max_epochs``, ``max_steps`` (-1: no limit), ``patience``: early stopping on ``val_loss`` (epochs
      without an improvement of at least ``min_delta``). The default 400 steps per stage is the CPU budget of
      the ``quick`` profile (docs/accuracy.md); on a GPU and MMAUD-sized data raise it or set -1 (epochs).
    - ``lambda_fusion``, ``lambda_img``, ``lambda_depth``: λ1..λ3 of eq. (12); ``beta``: β of eq. (15) on the
      batch mean of the per-sample KL. ``loss``: ``mse`` or ``smooth_l1`` (``smooth_l1_beta`` its knee),
      on standardised targets, averaged over the three axes.
    - ``class_steps``: at most this many Adam steps of the class head (``ModelConfig.classes``, set from the cache's labels when this
      is > 0), fitted on its own after the position training, over the best checkpoint's frozen latents
      (:mod:`prinet.train.class_head`; the position is that of a run without it, bit for bit). A cross-entropy term
      beside the position losses was measured and not adopted: a head trained with the position stops where
      the position's early stopping does (stage 2's best epoch was its first, 45 steps, with or without the term)
      and reached 28-45 % per frame (docs/accuracy.md, "Classification"). Not in the paper; 2000 by
      default, 0 (no class head) in the ``paper`` profile, whose Table I has none.
    - ``crop_epochs``: this many epochs of the crop classifier (:mod:`prinet.train.crop_class`, its learning
      rate annealed to zero over them, its last epoch kept), fitted after the position training of a run with
      classes whose model reads the crops (a two-stage run copies its image stage's); 0: none. It tells the
      types apart by their shape where the size cannot (docs/accuracy.md, "Classification"). Not in the paper;
      40 by default.
    - ``split_by``: ``sequence`` (default: no flight is in two parts) or ``frame`` (frames split at random, so
      neighbouring, near-duplicate frames of one flight land in train and test; the ``split`` experiment).
    - ``test_fraction``, ``n_folds``, ``split_seed``: the 8:2 sequence split and the grouped folds of its
      training part (one fold validates: early stopping and checkpoint selection); :attr:`split` hands them
      out as the :class:`~prinet.data.splits.SplitConfig` the splitter takes, :attr:`objective` the loss
      fields as a :class:`LossConfig`.
    - ``seed``: model initialisation, data order, dropout and VIB noise (0 is a valid seed).
    - ``num_workers``: DataLoader worker processes (0: load in the training process).
    - ``log_every_n_steps``: rows of ``metrics.csv``; ``deterministic``: ``torch.use_deterministic_algorithms``.
    - ``gradient_clip_norm``: clip the global gradient norm (``None``: off; the paper does not clip).
    - ``target``: the coordinates the network regresses (:mod:`prinet.train.targets`): ``ray`` (the position in
      the frame of the box centre's ray; default, see docs/training.md for the ablation) or ``lidar`` (the
      paper's LiDAR-frame position).
    - ``optimizer``: ``adamw`` (decoupled weight decay; default) or ``adam`` (L2 added to the gradient, which
      Adam's scaling turns into a pull to zero of every weight with small gradients).
    - ``schedule``: ``onecycle`` (linear warm-up over ``warmup_fraction`` of the planned steps from lr/25,
      then cosine decay; default) or ``constant``. The planned steps are ``max_steps``, or ``max_epochs``
      epochs when ``max_steps`` is -1.
    - ``point_dropout``: training-time LiDAR signal loss, the fraction of training samples whose depth-view
      points are thinned (:class:`~prinet.preprocess.dataset.PointDropout`; 0: off). ``fusion_point_dropout``
      replaces it for the fusion run of two-stage training (stage 2). Default 0 and 0.5: Depth Only learns
      clean views (thinned ones cost it half its accuracy), and the fusion learns, over frozen branches, to
      rely on the image branch where the depth view is thinned or empty (docs/accuracy.md).
    - ``occlusion``: training-time image occlusion, the fraction of training samples whose crops get one black
      square of side ``U(0, 40)`` px at 224 px (:class:`~prinet.preprocess.dataset.Occlusion`, the squares of the
      evaluation's ``--mask-size``; 0: off). ``fusion_occlusion`` replaces it in stage 2 (where it costs the reuse
      of the frozen image encoder's output). Default 0 in both: with the box prior, Image Only trained with 0.5 lost
      more clean than it gained occluded on held-out flights (1.84 -> 2.46 m over all test samples, 2.27 -> 2.25 m
      under Table II's 40 px squares; docs/accuracy.md, "Regimes").
    - ``empty_views``: train and validate on the samples whose depth view holds no LiDAR point too (caches keep
      them, flagged, so that evaluation and deployment answer them). ``None`` (default): the models that read an
      image do (Image Only, and the fusion, which must learn to answer there), the depth-only ones do not (an
      empty view carries no depth: trained on them, Depth Only's error on the samples with points grew from 0.072
      to 0.372 m on the demo's data; docs/accuracy.md, "Every instant"). ``True`` / ``False``: every model / none
      (``False`` was the default of version-8 runs).
    - ``fusion_max_steps``: ``max_steps`` of that fusion run (-1: epochs). Default 800, twice stage 1's: over
      frozen branches a step costs a quarter of an Image Only step, and PRI-Net's residual was still
      improving at 400 (0.208 -> 0.178 m on the quick data, docs/accuracy.md).
    - ``freeze_copied``: a run initialised from stage-1 runs (``init_from``, stage 2) keeps every module copied
      whole from them (the branch encoders and their heads) fixed: no gradient, batch norm and dropout in eval
      mode; only the new modules (fusion, bottleneck, regressor) train. Default ``True``; ``False`` is the
      paper's fine-tuning at ``lr_encoder``, under which the depth branch lost most of its stage-1 accuracy
      (its batch-norm statistics re-estimated on stage 2's thinned views; docs/accuracy.md).
    """

    lr_new: float = 1e-3
    lr_encoder: float = 1e-4
    weight_decay: float = 5e-4
    batch_size: int = 32
    max_epochs: int = 100
    max_steps: int = 400
    patience: int = 10
    min_delta: float = 0.0
    lambda_fusion: float = 1.0
    lambda_img: float = 0.5
    lambda_depth: float = 0.5
    beta: float = 1e-5
    loss: Literal["mse", "smooth_l1"] = "mse"
    smooth_l1_beta: float = 1.0
    test_fraction: float = 0.2
    n_folds: int = 5
    split_seed: int = 0
    seed: int = 0
    num_workers: int = 0
    log_every_n_steps: int = 10
    deterministic: bool = False
    gradient_clip_norm: float | None = None
    target: Literal["ray", "lidar"] = "ray"
    optimizer: Literal["adamw", "adam"] = "adamw"
    schedule: Literal["onecycle", "constant"] = "onecycle"
    warmup_fraction: float = 0.15
    point_dropout: float = 0.0
    fusion_point_dropout: float = 0.5
    occlusion: float = 0.0
    fusion_occlusion: float = 0.0
    fusion_max_steps: int = 800
    class_steps: int = 2000
    crop_epochs: int = 40
    freeze_copied: bool = True
    empty_views: bool | None = None
    split_by: Literal["sequence", "frame"] = "sequence"

    @property
    def split(self) -> SplitConfig:
        """The split part (``test_fraction``, ``n_folds``, ``split_seed``, ``split_by``) as the splitter takes it."""
        return SplitConfig(self.test_fraction, self.n_folds, self.split_seed, self.split_by)

    @property
    def objective(self) -> LossConfig:
        """The loss part (eq. (12) weights, β, the regression loss) as :mod:`prinet.train.losses` takes it."""
        return LossConfig(
            self.lambda_fusion,
            self.lambda_img,
            self.lambda_depth,
            self.beta,
            self.loss,
            self.smooth_l1_beta,
        )

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"TrainConfig.{f.name}: expected a finite number, found {value}")
        positive = {
            "lr_new": self.lr_new,
            "lr_encoder": self.lr_encoder,
            "batch_size": self.batch_size,
            "max_epochs": self.max_epochs,
            "patience": self.patience,
            "log_every_n_steps": self.log_every_n_steps,
            "smooth_l1_beta": self.smooth_l1_beta,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"TrainConfig.{name}: expected > 0, found {value}")
        non_negative = {
            "weight_decay": self.weight_decay,
            "min_delta": self.min_delta,
            "beta": self.beta,
            "lambda_fusion": self.lambda_fusion,
            "lambda_img": self.lambda_img,
            "lambda_depth": self.lambda_depth,
            "num_workers": self.num_workers,
            "seed": self.seed,
            "split_seed": self.split_seed,
        }
        for name, value in non_negative.items():
            if value < 0:
                raise ValueError(f"TrainConfig.{name}: expected >= 0, found {value}")
        if self.crop_epochs < 0:
            raise ValueError(
                f"TrainConfig.crop_epochs: expected >= 0 (0: no crop classifier), found {self.crop_epochs}"
            )
        if self.class_steps < 0:
            raise ValueError(
                f"TrainConfig.class_steps: expected >= 0 (0: no class head), found {self.class_steps}"
            )
        for name in ("max_steps", "fusion_max_steps"):
            steps = getattr(self, name)
            if steps == 0 or steps < -1:
                raise ValueError(f"TrainConfig.{name}: expected -1 (no limit) or >= 1, found {steps}")
        for name, allowed in (
            ("target", ("ray", "lidar")),
            ("optimizer", ("adamw", "adam")),
            ("schedule", ("onecycle", "constant")),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"TrainConfig.{name}: expected one of {list(allowed)}, found {getattr(self, name)!r}"
                )
        if not 0.0 < self.warmup_fraction < 1.0:
            raise ValueError(
                f"TrainConfig.warmup_fraction: expected a value in (0, 1), found {self.warmup_fraction}"
            )
        for name in ("point_dropout", "fusion_point_dropout", "occlusion", "fusion_occlusion"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(
                    f"TrainConfig.{name}: expected a fraction in [0, 1], found {getattr(self, name)}"
                )
        if self.loss not in ("mse", "smooth_l1"):
            raise ValueError(f"TrainConfig.loss: expected 'mse' or 'smooth_l1', found {self.loss!r}")
        _ = self.split  # SplitConfig checks test_fraction and n_folds
        if self.gradient_clip_norm is not None and self.gradient_clip_norm <= 0:
            raise ValueError(
                f"TrainConfig.gradient_clip_norm: expected > 0 or None, found {self.gradient_clip_norm}"
            )


@dataclass(frozen=True)
class HardwareConfig:
    """Where a run trains: passed through to ``lightning.pytorch.Trainer``.

    ``devices`` is an int, ``"auto"`` or a comma list of device ids (``"0,1"``); ``strategy`` e.g. ``"auto"``,
    ``"ddp"``; ``precision`` e.g. ``"32-true"`` or ``"bf16-mixed"``.
    """

    accelerator: str = "cpu"
    devices: str = "1"
    num_nodes: int = 1
    strategy: str = "auto"
    precision: str = "32-true"

    def __post_init__(self) -> None:
        if self.num_nodes < 1:
            raise ValueError(f"HardwareConfig.num_nodes: expected >= 1, found {self.num_nodes}")

    def trainer_devices(self) -> int | str | list[int]:
        """``devices`` in the form Lightning takes."""
        text = self.devices.strip()
        if text.isdigit():
            return int(text)
        if "," in text:
            return [int(d) for d in text.split(",") if d.strip()]
        return text


DEFAULT_TRAIN = TrainConfig()
DEFAULT_HARDWARE = HardwareConfig()
