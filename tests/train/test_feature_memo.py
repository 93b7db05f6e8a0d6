"""A frozen stereo encoder runs once per sample in stage 2 (``FeatureMemo``) and trains the same run as running
it at every step."""

import lightning.pytorch as pl
import pytest
import torch

from prinet.models import ModelConfig, build_model, example_batch
from prinet.train import TrainConfig, train_run, train_stages
from prinet.train.checkpoint import load_model
from prinet.train.module import FeatureMemo, LocalizationModule

CFG = TrainConfig(n_folds=2, batch_size=4, max_epochs=3)


class CountEncoded(pl.Callback):
    """Samples that went through the stereo encoder during fit."""

    def __init__(self):
        self.samples = 0

    def on_fit_start(self, trainer, pl_module):
        def hook(module, args, output):
            self.samples += output.shape[0]

        pl_module.model.image_encoder.register_forward_hook(hook)


def stage2(tmp_path, cache, name):
    count = CountEncoded()
    stage1 = {
        "image": tmp_path / "two" / "stage1" / "image_only",
        "depth": tmp_path / "two" / "stage1" / "depth_only",
    }
    summary = train_run(
        tmp_path / name, cache, "prinet", train=CFG, init_from=stage1, progress=False, callbacks=[count]
    )
    return summary, count.samples, load_model(tmp_path / name / "last.ckpt").model.state_dict()


def test_reused_features_train_the_same_run(tiny_cache, tmp_path, monkeypatch):
    train_stages(tmp_path / "two", tiny_cache, "prinet", train=CFG, progress=False)  # the stage-1 runs
    memo_summary, memo_count, memo_state = stage2(tmp_path, tiny_cache, "memo")
    monkeypatch.setattr(LocalizationModule, "reuse_frozen_features", False)
    plain_summary, plain_count, plain_state = stage2(tmp_path, tiny_cache, "plain")
    assert memo_summary["global_step"] == plain_summary["global_step"] == 6  # 3 epochs of 2 batches
    # one train and one val sequence of 8 samples: each encoded once, against every step and validation
    assert memo_count == 16 and plain_count == 3 * 16
    assert memo_summary["best_val_loss"] == pytest.approx(plain_summary["best_val_loss"], rel=1e-5)
    for key, value in plain_state.items():
        torch.testing.assert_close(memo_state[key], value, rtol=1e-5, atol=1e-6, msg=key)


def test_the_memo_hands_each_sample_its_own_feature():
    model = build_model("prinet", ModelConfig(crop_hw=(64, 64), depth_hw=(64, 64))).eval()
    memo = FeatureMemo(model)
    batch = example_batch(model.cfg, batch_size=4, seed=3)
    first = memo(batch.__class__(**{**batch.__dict__, "index": torch.tensor([7, 2, 9, 4])}))
    with torch.no_grad():
        expected = model.image_feature(batch)
    torch.testing.assert_close(first.image_feature, expected)
    # reordered and partly new: known rows come from the memo, the batch is encoded once for the new one
    again = batch.__class__(**{**batch.__dict__, "index": torch.tensor([4, 7, 2, 9])})
    assert torch.equal(memo(again).image_feature, expected[[3, 0, 1, 2]])
    assert sorted(memo.rows) == [2, 4, 7, 9]
