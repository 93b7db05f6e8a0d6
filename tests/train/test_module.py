"""Differential learning rates, stage-1 copying, early stopping and checkpoint selection on a scripted loss."""

import lightning.pytorch as pl
import pytest
import torch
from torch.utils.data import DataLoader, TensorDataset

from prinet.models import STAGE1_ROLES
from prinet.profiles import model_profile
from prinet.train.checkpoint import read_checkpoint
from prinet.train.config import TrainConfig
from prinet.train.module import LocalizationModule, epoch_seed, optimizer_groups
from prinet.train.targets import TargetSpace
from prinet.train.trainer import quiet_lightning, run_callbacks

CFG = model_profile("quick")


def test_copied_encoders_train_at_lr_encoder_and_the_rest_at_lr_new():
    torch.manual_seed(0)
    module = LocalizationModule("prinet", CFG, TrainConfig(), TargetSpace("lidar", (0, 0, 0), (1, 1, 1)))
    state = module.model.state_dict()
    image_keys = [k for k in state if k.startswith(STAGE1_ROLES["image"].prefixes)]
    fine_tuned = TrainConfig(lr_new=1e-4, lr_encoder=1e-5, freeze_copied=False)
    groups = optimizer_groups(module.model, image_keys, fine_tuned)
    by_name = {g["name"]: g for g in groups}
    assert [g["name"] for g in groups] == ["encoder", "new"]
    assert by_name["encoder"]["lr"] == 1e-5 and by_name["new"]["lr"] == 1e-4
    names = {id(p): n for n, p in module.model.named_parameters()}
    fine = {names[id(p)] for p in by_name["encoder"]["params"]}
    # only the copied image encoder is fine-tuned: its head is new, and so is the (not copied) depth encoder
    assert fine == {n for n, _ in module.model.named_parameters() if n.startswith("image_encoder.")}
    assert any(names[id(p)].startswith("depth_encoder.") for p in by_name["new"]["params"])
    total = sum(p.numel() for g in groups for p in g["params"])
    assert total == sum(p.numel() for p in module.model.parameters())
    assert [g["name"] for g in optimizer_groups(module.model, [], TrainConfig())] == [
        "new"
    ]  # stage 1 / scratch
    # freeze_copied (the default): the copied image encoder and head are in no group, the rest is new
    (frozen,) = optimizer_groups(module.model, image_keys, TrainConfig())
    assert {names[id(p)] for p in frozen["params"]} == set(names.values()) - set(image_keys)


def test_epoch_seeds_differ_per_epoch_and_rank():
    seeds = {epoch_seed(0, e, r) for e in range(4) for r in range(2)}
    assert len(seeds) == 8 and epoch_seed(0, 1, 0) == epoch_seed(0, 1, 0)


class Scripted(pl.LightningModule):
    """Logs a scripted val_loss per epoch; trains a scalar so the loop has something to do."""

    def __init__(self, losses):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.losses = losses

    def training_step(self, batch, batch_idx):
        return (self.w - batch[0].mean()) ** 2

    def validation_step(self, batch, batch_idx):
        self.log("val_loss", torch.tensor(self.losses[self.current_epoch]))

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def test_early_stopping_and_best_checkpoint_follow_the_scripted_loss(tmp_path):
    losses = [5.0, 4.0, 4.5, 3.0, 3.2, 3.1, 3.05, 2.0, 1.0]
    stopper, saver = run_callbacks(TrainConfig(patience=3), tmp_path)
    data = DataLoader(TensorDataset(torch.ones(4, 1)), batch_size=2)
    trainer = pl.Trainer(
        max_epochs=len(losses),
        callbacks=[stopper, saver],
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
    )
    with quiet_lightning():
        trainer.fit(Scripted(losses), data, data)
    assert trainer.current_epoch == 7  # epochs 0..6 ran: 3 without improvement after epoch 3
    assert stopper.stopped_epoch == 6 and saver.best_epoch == 3 and saver.best_score == 3.0
    best = torch.load(tmp_path / "best.ckpt", weights_only=True)
    last = torch.load(tmp_path / "last.ckpt", weights_only=True)
    assert best["epoch"] == 3 and last["epoch"] == 6
    assert "optimizer_states" not in best and "optimizer_states" in last
    with pytest.raises(ValueError, match="not a prinet checkpoint"):
        read_checkpoint(tmp_path / "best.ckpt")  # a plain Lightning checkpoint is refused
