"""``LocalizationModule``: the LightningModule that trains any registered variant (paper section V-A).

It regresses targets in its :class:`~prinet.train.targets.TargetSpace` (``ray`` or ``lidar``, standardised with
training statistics; the space travels in every checkpoint), computes the objective of :mod:`prinet.train.losses`,
and builds Adam(W) with two learning rates: encoder parameters copied from stage-1 runs (``pretrained_keys``) at
``lr_encoder``, all others at ``lr_new``, under the configured schedule (one-cycle: warm-up, then cosine decay over
the planned steps; or constant). With ``freeze_copied`` the modules copied whole from stage-1 runs (the branch
encoders and heads) are not trained at all (:func:`frozen_modules`); a frozen stereo encoder then runs once per
sample, not once per step: its output is kept by cache index (:class:`FeatureMemo`) and handed to the model as
``Batch.image_feature``: stage-2 steps after the first epoch 2.2x faster on a CPU (``bench/stage2.py``).

Randomness: the global torch generator (dropout, VIB ε) is reseeded at every epoch start from
``(seed, epoch, rank)``, so a run resumed from ``last.ckpt`` continues exactly as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import lightning.pytorch as pl
import numpy as np
import torch
from torch import Tensor, nn

from prinet.config import to_dict
from prinet.models import Batch, LocalizationModel, ModelConfig, build_model
from prinet.train.config import TrainConfig
from prinet.train.losses import localization_loss
from prinet.train.metrics import AXES
from prinet.train.records import CheckpointMeta
from prinet.train.targets import TargetSpace


def epoch_seed(seed: int, epoch: int, rank: int) -> int:
    """The torch seed of one epoch on one rank (independent streams for every triple)."""
    return int(np.random.SeedSequence([seed, epoch, rank]).generate_state(1)[0])


def frozen_modules(
    model: LocalizationModel, pretrained_keys: Sequence[str], cfg: TrainConfig
) -> list[nn.Module]:
    """The top-level modules ``cfg.freeze_copied`` keeps fixed: those whose every parameter was copied from a
    stage-1 run (``pretrained_keys``); none without ``freeze_copied``."""
    if not cfg.freeze_copied:
        return []
    keys = set(pretrained_keys)
    frozen = []
    for name, child in model.named_children():
        names = [f"{name}.{n}" for n, _ in child.named_parameters()]
        if names and all(n in keys for n in names):
            frozen.append(child)
    return frozen


class FeatureMemo:
    """A frozen stereo encoder's output x^c per cache sample, computed the first time a sample is seen.

    Valid because the encoder's weights never change and it runs in eval mode, and because the loaders set
    ``Batch.index`` only where the crops are as cached (no image noise).
    """

    def __init__(self, model: LocalizationModel) -> None:
        self.model = model
        self.rows: dict[int, Tensor] = {}  # cache index -> (128,)

    def __call__(self, batch: Batch) -> Batch:
        """``batch`` with ``image_feature`` set. Shapes: batch.index (B,) -> image_feature (B, 128)"""
        keys = batch.index.tolist()
        if any(k not in self.rows for k in keys):
            with torch.no_grad():
                for k, row in zip(keys, self.model.image_feature(batch)):
                    self.rows.setdefault(k, row)
        return dataclasses.replace(batch, image_feature=torch.stack([self.rows[k] for k in keys]))


def optimizer_groups(
    model: LocalizationModel, pretrained_keys: Sequence[str], cfg: TrainConfig
) -> list[dict]:
    """Adam parameter groups: ``encoder`` (copied encoder weights, ``lr_encoder``) and ``new`` (``lr_new``).

    An encoder parameter not in ``pretrained_keys`` (e.g. a depth encoder trained from scratch) is new.
    The ``encoder`` group is left out when empty, so the group layout is fixed by ``pretrained_keys``;
    the parameters of :func:`frozen_modules` are in no group.
    """
    encoder_ids = {id(p) for p in model.parameter_groups()["encoder"]}
    frozen = {id(p) for m in frozen_modules(model, pretrained_keys, cfg) for p in m.parameters()}
    keys = set(pretrained_keys)
    fine, new = [], []
    for name, param in model.named_parameters():
        if id(param) in frozen:
            continue
        (fine if id(param) in encoder_ids and name in keys else new).append(param)
    groups = [{"params": new, "lr": cfg.lr_new, "name": "new"}]
    if fine:
        groups.insert(0, {"params": fine, "lr": cfg.lr_encoder, "name": "encoder"})
    return groups


def describe_groups(groups: list[dict]) -> dict:
    """``{name: {"lr", "tensors", "parameters"}}`` of optimizer groups, for ``config.json``."""
    return {
        g["name"]: {
            "lr": g["lr"],
            "tensors": len(g["params"]),
            "parameters": int(sum(p.numel() for p in g["params"])),
        }
        for g in groups
    }


class LocalizationModule(pl.LightningModule):
    """Trains variant ``model_name`` on targets standardised in ``target_space``.

    ``target_mean``, ``target_std`` (3,) are buffers of the space's statistics (kept in the state dict, so a
    checkpoint's normalisation can be compared without its metadata).
    """

    #: FeatureMemo where the stereo encoder is frozen (tests compare against False)
    reuse_frozen_features = True

    def __init__(
        self,
        model_name: str,
        model_config: ModelConfig,
        train_config: TrainConfig,
        target_space: TargetSpace,
        pretrained_keys: Sequence[str] = (),
    ) -> None:
        super().__init__()
        self.model_name, self.train_config, self.target_space = model_name, train_config, target_space
        self.model: LocalizationModel = build_model(model_name, model_config)
        self.register_buffer("target_mean", torch.tensor(target_space.mean, dtype=torch.float32))
        self.register_buffer("target_std", torch.tensor(target_space.std, dtype=torch.float32))
        self.pretrained_keys = tuple(pretrained_keys)
        self._val: dict[str, Tensor] = {}
        self._frozen: list[nn.Module] = []  # frozen_modules, set by configure_optimizers
        self._memo: FeatureMemo | None = None  # set by configure_optimizers (frozen stereo encoder)

    def forward(self, batch: Batch) -> Tensor:
        """Predicted positions in metres (LiDAR frame). Shapes: -> (B, 3)."""
        return self.target_space.decode(self.model(batch), batch.require("bbox", "the target space"))

    def _step(self, batch: Batch):
        if batch.target is None:
            raise ValueError("training batch has no target")
        target = self.target_space.encode(batch.target, batch.require("bbox", "the target space"))  # (B, 3)
        if self._memo is not None and batch.index is not None:
            batch = self._memo(batch)
        latent = self.model.encode(batch)
        pred = self.model.regress(latent)  # (B, 3), standardised
        terms = localization_loss(
            self.model, latent, pred, target, self.train_config.objective, batch.n_points
        )
        return terms, pred

    def training_step(self, batch: Batch, batch_idx: int) -> Tensor:
        terms, _ = self._step(batch)
        logged = {f"train_{k}": v.detach() for k, v in terms.as_dict().items()}
        self.log_dict(logged, on_step=True, on_epoch=True, batch_size=batch.batch_size)
        self.log("loss", terms.total.detach(), prog_bar=True, logger=False, batch_size=batch.batch_size)
        return terms.total

    def on_train_epoch_start(self) -> None:
        torch.manual_seed(epoch_seed(self.train_config.seed, self.current_epoch, self.global_rank))

    def on_validation_epoch_start(self) -> None:
        self._val = {}

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        terms, pred = self._step(batch)
        n = batch.batch_size
        err_m = self.target_space.decode(pred, batch.bbox) - batch.target  # (B, 3) metres, LiDAR frame
        sums = {f"val_{k}": v.detach() * n for k, v in terms.as_dict().items()}
        sums["sq_err_m"] = (err_m.detach() ** 2).sum(dim=0)
        sums["n"] = torch.tensor(float(n), device=pred.device)
        for k, v in sums.items():
            self._val[k] = self._val[k] + v if k in self._val else v

    def on_validation_epoch_end(self) -> None:
        if not self._val:
            return
        keys = sorted(self._val)
        flat = torch.cat([self._val[k].reshape(-1).double() for k in keys])
        flat = self.trainer.strategy.reduce(flat, reduce_op="sum")  # exact over ranks (uneven shards)
        sizes = [self._val[k].numel() for k in keys]
        total = dict(zip(keys, torch.split(flat, sizes)))
        n = total.pop("n")[0]
        rmse = torch.sqrt(total.pop("sq_err_m") / n)
        logged = {k: (v[0] / n).float() for k, v in total.items()}
        logged.update({f"val_rmse_{a}_m": rmse[i].float() for i, a in enumerate(AXES)})
        logged["val_rmse_mean_m"] = rmse.mean().float()
        self.log("val_loss", logged.pop("val_loss"), prog_bar=True, sync_dist=True)
        self.log_dict(logged, sync_dist=True)

    def on_train_batch_start(self, batch: Batch, batch_idx: int) -> None:
        # Lightning switches the whole model to train mode around each validation: frozen modules stay in
        # eval mode (batch-norm statistics and dropout as at the end of stage 1).
        for module in self._frozen:
            module.eval()

    def configure_optimizers(self):
        cfg = self.train_config
        self._frozen = frozen_modules(self.model, self.pretrained_keys, cfg)  # fixed once training starts
        for module in self._frozen:
            module.requires_grad_(False)
        frozen_encoder = getattr(self.model, "image_encoder", None) in self._frozen
        self._memo = FeatureMemo(self.model) if self.reuse_frozen_features and frozen_encoder else None
        groups = optimizer_groups(self.model, self.pretrained_keys, cfg)
        # foreach: one fused kernel per op over all tensors (~1.6x faster than the per-tensor loop on CPU)
        adam = torch.optim.AdamW if cfg.optimizer == "adamw" else torch.optim.Adam
        optimizer = adam(groups, weight_decay=cfg.weight_decay, foreach=True)
        if cfg.schedule == "constant":
            return optimizer
        scheduler = torch.optim.lr_scheduler.OneCycleLR(
            optimizer,
            max_lr=[g["lr"] for g in groups],
            total_steps=max(int(self.trainer.estimated_stepping_batches), 1),
            pct_start=cfg.warmup_fraction,
        )  # warm-up from lr/25, then cosine decay to lr/2.5e5 at the planned last step
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}

    def on_save_checkpoint(self, ckpt: dict) -> None:
        meta = CheckpointMeta(
            model=self.model_name,
            model_config=self.model.cfg,
            train_config=self.train_config,
            target_mean=tuple(self.target_mean.tolist()),
            target_std=tuple(self.target_std.tolist()),
            pretrained_keys=tuple(self.pretrained_keys),
            target_space=self.target_space,
        )
        ckpt["prinet"] = to_dict(meta)
