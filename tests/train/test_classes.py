"""Classification in training: the class head over z, its cross-entropy term, and the run's class list."""

import dataclasses

import numpy as np
import pytest
import torch

from prinet.models import build_model, example_batch
from prinet.models.config import TABLE_I
from prinet.preprocess.cache import Cache
from prinet.profiles import model_profile
from prinet.train import TrainConfig
from prinet.train.checkpoint import load_model
from prinet.train.data import cache_classes, check_classes, part_indices
from prinet.train.evaluate import predict_m, predict_outputs
from prinet.train.fit import with_classes
from prinet.train.losses import class_indices, localization_loss
from prinet.train.records import read_run_record

CFG = dataclasses.replace(model_profile("quick"), classes=(0, 2, 5))


def test_class_indices_map_ids_to_head_outputs():
    ids = torch.tensor([5, 0, -1, 3, 2])
    assert class_indices(ids, (0, 2, 5)).tolist() == [2, 0, -1, -1, 1]


@pytest.mark.parametrize("name", ["prinet", "image_only", "depth_only", "simple_concat"])
def test_the_class_head_reads_z_alone(name):
    model = build_model(name, CFG)
    latent = model.encode(example_batch(model.cfg, 3))
    logits = model.classify(latent)
    assert logits.shape == (3, 3)
    torch.testing.assert_close(logits, model.class_head(latent.z))
    assert any(p is model.class_head.fc1.weight for p in model.parameter_groups()["new"])


def test_no_classes_no_head_and_table_i_unchanged():
    assert build_model("prinet").class_head is None
    assert sum(p.numel() for p in build_model("prinet").parameters()) == 22_912_284
    with pytest.raises(ValueError, match="no class head"):
        model = build_model("depth_only", model_profile("quick"))
        model.classify(model.encode(example_batch(model.cfg, 2)))
    with pytest.raises(ValueError, match="distinct class ids >= 0"):
        dataclasses.replace(TABLE_I, classes=(1, 1))


def test_cross_entropy_term_counts_known_classes_only():
    torch.manual_seed(0)
    model = build_model("depth_only", CFG)
    batch = example_batch(model.cfg, 4)
    latent = model.encode(batch)
    pred = model.regress(latent)
    target = torch.zeros_like(pred)
    labels = torch.tensor([0, -1, 2, 1])
    cfg = dataclasses.replace(TrainConfig().objective, lambda_class=0.5)
    terms = localization_loss(model, latent, pred, target, cfg, batch.n_points, labels)
    expected = torch.nn.functional.cross_entropy(model.classify(latent)[[0, 2, 3]], labels[[0, 2, 3]])
    torch.testing.assert_close(terms.cls, expected)
    torch.testing.assert_close(terms.total, terms.fusion + 0.5 * expected)
    assert "loss_class" in terms.as_dict()
    off = localization_loss(model, latent, pred, target, TrainConfig(lambda_class=0).objective, None, labels)
    assert off.cls is None and torch.equal(off.total, off.fusion)
    unknown = localization_loss(model, latent, pred, target, cfg, None, torch.full((4,), -1))
    assert unknown.cls is None


def test_the_run_takes_its_classes_from_the_cache(tiny_cache):
    cache = Cache(tiny_cache)
    assert cache_classes(cache) == (0, 1, 2, 3)  # the synthetic labels: i % 4
    base = model_profile("quick")
    assert with_classes(base, cache, TrainConfig()).classes == (0, 1, 2, 3)
    assert with_classes(CFG, cache, TrainConfig(lambda_class=0)).classes == ()
    wider = dataclasses.replace(base, classes=(3, 2, 1, 0, 4))
    assert with_classes(wider, cache, TrainConfig()).classes == (3, 2, 1, 0, 4)  # its order is kept
    with pytest.raises(ValueError, match=r"class ids \[1, 3\] that the asked model config does not know"):
        with_classes(CFG, cache, TrainConfig())
    with pytest.raises(ValueError, match=r"run R does not know .*in order: \[0, 2\]"):
        check_classes((0, 2), cache, "run R")
    check_classes((), cache, "run R")  # no class head: nothing to refuse


def test_a_trained_run_records_its_classes_and_predicts_probabilities(tiny_run, tiny_cache):
    record = read_run_record(tiny_run)
    assert record.model.config.classes == (0, 1, 2, 3) and record.train.lambda_class == 0.1
    loaded = load_model(tiny_run / "best.ckpt")
    cache = Cache(tiny_cache)
    idx = part_indices(cache, record.split, "test")
    pos, probs = predict_outputs(loaded, cache, idx)
    assert probs.shape == (len(idx), 4) and np.allclose(probs.sum(axis=1), 1.0)
    np.testing.assert_array_equal(pos, predict_m(loaded, cache, idx))
    metrics = [line for line in (tiny_run / "metrics.csv").read_text().splitlines()[:1]]
    assert "val_class_accuracy" in metrics[0] and "val_loss_class" in metrics[0]


def test_the_class_cue_puts_the_box_size_into_z():
    """With classes, PRI-Net's bottleneck reads the box size features beside x^pre: with x^c and the depth view
    fixed, a larger box moves z; without the cue it cannot."""
    base = model_profile("quick")
    batch = example_batch(dataclasses.replace(base, classes=(0, 1)), 3)
    batch = dataclasses.replace(batch, image_feature=torch.randn(3, 128))
    bigger = batch.bbox.clone()
    bigger[:, 6:] *= 2.0  # twice the width and height, same centre
    for cue, moves in ((True, True), (False, False)):
        torch.manual_seed(0)
        model = build_model("prinet", dataclasses.replace(base, classes=(0, 1), class_cue=cue)).eval()
        assert model.bottleneck.mu.in_features == 128 + (6 if cue else 0)
        assert "n_points" in model.input_fields
        z = model.encode(batch).z
        z2 = model.encode(dataclasses.replace(batch, bbox=bigger)).z
        assert (not torch.allclose(z, z2)) is moves


def test_validation_monitors_the_position_objective():
    """val_loss (early stopping, the best checkpoint) leaves the class term out; val_loss_class reports it."""
    from prinet.train.module import LocalizationModule
    from prinet.train.targets import TargetSpace

    torch.manual_seed(0)
    module = LocalizationModule(
        "depth_only", CFG, TrainConfig(), TargetSpace("lidar", (0, 0, 0), (1, 1, 1))
    ).eval()
    batch = dataclasses.replace(example_batch(module.model.cfg, 4), class_id=torch.tensor([0, 2, 5, -1]))
    terms, *_ = module._step(batch)
    module.on_validation_epoch_start()
    with torch.no_grad():
        module.validation_step(batch, 0)
    val = {k: v / module._val["n"] for k, v in module._val.items() if k.startswith("val_")}
    torch.testing.assert_close(val["val_loss"], terms.position)
    torch.testing.assert_close(val["val_loss_class"], terms.cls)
    assert terms.total > terms.position and module._val["class_known"] == 3
