"""Classification in training: the class head over z, its own stage after the position training, the class list."""

import dataclasses

import numpy as np
import pytest
import torch

from prinet.models import build_model, example_batch
from prinet.models.config import TABLE_I
from prinet.preprocess.cache import Cache
from prinet.profiles import model_profile
from prinet.storage import read_json
from prinet.train import TrainConfig, train_run
from prinet.train.checkpoint import load_model
from prinet.train.class_head import PATIENCE, class_indices, train_head
from prinet.train.data import cache_classes, check_classes, part_indices
from prinet.train.evaluate import predict_m, predict_outputs
from prinet.train.fit import with_classes
from prinet.train.records import read_run_record

CFG = dataclasses.replace(model_profile("quick"), classes=(0, 2, 5))


def test_class_indices_map_ids_to_head_outputs():
    ids = torch.tensor([5, 0, -1, 3, 2])
    assert class_indices(ids, (0, 2, 5)).tolist() == [2, 0, -1, -1, 1]


@pytest.mark.parametrize("name", ["image_only", "depth_only", "simple_concat", "prinet"])
def test_the_class_head_reads_what_the_edge_sends(name):
    model = build_model(name, CFG)
    latent = model.encode(example_batch(model.cfg, 3))
    logits = model.classify(latent)
    assert logits.shape == (3, 3)
    torch.testing.assert_close(logits, model.class_head(model.class_input(latent)))
    assert not model.class_input(latent).requires_grad  # the position training never feels it
    if name == "prinet":  # the cue, after the bottleneck's k values
        assert latent.z.shape == (3, 32 + 6) and model.class_input_dim == 6
        torch.testing.assert_close(model.class_input(latent), latent.z[:, 32:])
    else:
        torch.testing.assert_close(model.class_input(latent), latent.z)


def test_no_classes_no_head_and_table_i_unchanged():
    assert build_model("prinet").class_head is None and build_model("prinet").latent_dim == 32
    assert sum(p.numel() for p in build_model("prinet").parameters()) == 22_912_284
    with pytest.raises(ValueError, match="no class head"):
        model = build_model("depth_only", model_profile("quick"))
        model.classify(model.encode(example_batch(model.cfg, 2)))
    with pytest.raises(ValueError, match="distinct class ids >= 0"):
        dataclasses.replace(TABLE_I, classes=(1, 1))


def test_the_class_cue_carries_the_box_size_and_leaves_the_position_alone():
    """With x^c and the depth view fixed, a larger box moves the cue (z's last 6 values), not the bottleneck's k
    values, and the regressor reads those alone: the position is that of the model without classes."""
    base = model_profile("quick")
    batch = example_batch(dataclasses.replace(base, classes=(0, 1)), 3)
    batch = dataclasses.replace(batch, image_feature=torch.randn(3, 128))
    bigger = batch.bbox.clone()
    bigger[:, 6:] *= 2.0  # twice the width and height, same centre
    torch.manual_seed(0)
    model = build_model("prinet", dataclasses.replace(base, classes=(0, 1))).eval()
    torch.manual_seed(0)
    plain = build_model("prinet", base).eval()
    assert "n_points" in model.input_fields
    z, z2 = model.encode(batch).z, model.encode(dataclasses.replace(batch, bbox=bigger)).z
    torch.testing.assert_close(z[:, :32], z2[:, :32])
    assert not torch.allclose(z[:, 32:], z2[:, 32:])
    torch.testing.assert_close(model(batch), plain(batch))  # same weights (seeded), same position


def test_the_run_takes_its_classes_from_the_cache(tiny_cache):
    cache = Cache(tiny_cache)
    assert cache_classes(cache) == (0, 1, 2, 3)  # the synthetic labels: i % 4
    base = model_profile("quick")
    assert with_classes(base, cache, TrainConfig()).classes == (0, 1, 2, 3)
    assert with_classes(CFG, cache, TrainConfig(class_steps=0)).classes == ()
    wider = dataclasses.replace(base, classes=(3, 2, 1, 0, 4))
    assert with_classes(wider, cache, TrainConfig()).classes == (3, 2, 1, 0, 4)  # its order is kept
    with pytest.raises(ValueError, match=r"class ids \[1, 3\] that the asked model config does not know"):
        with_classes(CFG, cache, TrainConfig())
    with pytest.raises(ValueError, match=r"run R does not know .*in order: \[0, 2\]"):
        check_classes((0, 2), cache, "run R")
    check_classes((), cache, "run R")  # no class head: nothing to refuse
    with pytest.raises(ValueError, match="class_steps: expected >= 0"):
        TrainConfig(class_steps=-1)


def test_a_trained_run_records_its_classes_and_predicts_probabilities(tiny_run, tiny_cache):
    record = read_run_record(tiny_run)
    assert record.model.config.classes == (0, 1, 2, 3) and record.train.class_steps == 2000
    fitted = read_json(tiny_run / "summary.json")["class_head"]
    assert fitted["steps"] == 2000 and 0 < fitted["best_step"] <= 2000 and fitted["train_samples"] == 8
    loaded = load_model(tiny_run / "best.ckpt")
    cache = Cache(tiny_cache)
    idx = part_indices(cache, record.split, "test")
    pos, probs = predict_outputs(loaded, cache, idx)
    assert probs.shape == (len(idx), 4) and np.allclose(probs.sum(axis=1), 1.0)
    np.testing.assert_array_equal(pos, predict_m(loaded, cache, idx))


def test_classes_cost_the_position_nothing(tiny_run, tiny_cache, tmp_path):
    """The same run without a class head (class_steps 0) predicts the same positions, bit for bit."""
    plain = tmp_path / "plain"
    train = TrainConfig(n_folds=2, batch_size=4, max_epochs=1, class_steps=0)
    train_run(plain, tiny_cache, "depth_only", train=train, progress=False)
    assert read_run_record(plain).model.config.classes == ()
    cache = Cache(tiny_cache)
    idx = np.arange(len(cache))
    a, b = load_model(tiny_run / "best.ckpt"), load_model(plain / "best.ckpt")
    assert b.model.class_head is None
    np.testing.assert_array_equal(predict_m(a, cache, idx), predict_m(b, cache, idx))


def test_train_head_learns_and_folds_its_standardisation():
    """Four classes by the second of three inputs (scaled far from unit: the standardisation matters); the folded
    head reads raw inputs and scores what validation measured; an uninformative input stays near chance."""
    from prinet.models.heads import MLPHead

    g = torch.Generator().manual_seed(0)
    x = torch.randn(600, 3, generator=g) * torch.tensor([1.0, 50.0, 0.01]) + torch.tensor([0.0, 300.0, 5.0])
    y = torch.bucketize(x[:, 1].contiguous(), torch.tensor([266.3, 300.0, 333.7]))  # quartiles of N(300, 50)
    torch.manual_seed(0)
    head = MLPHead(3, out=4)
    result = train_head(head, x[:400], y[:400], x[400:], y[400:], steps=800, seed=0)
    assert result["val_accuracy"] > 0.9 and result["train_samples"] == 400 and result["val_samples"] == 200
    assert result["best_step"] % 100 == 0 or result["best_step"] == 800
    with torch.no_grad():
        accuracy = float((head(x[400:]).argmax(dim=1) == y[400:]).float().mean())
    assert accuracy == pytest.approx(result["val_accuracy"], abs=1e-6)
    first = {k: v.clone() for k, v in head.state_dict().items()}
    train_head(head, x[:400], y[:400], x[400:], y[400:], steps=800, seed=0)  # a refit starts afresh
    assert all(torch.equal(first[k], v) for k, v in head.state_dict().items())
    # labels the inputs do not carry: validation stops improving, and the fit stops PATIENCE steps after its best
    noise = torch.randint(0, 4, (600,), generator=g)
    result = train_head(head, x[:400], noise[:400], x[400:], noise[400:], steps=20_000, seed=0)
    assert result["stopped_step"] == result["best_step"] + PATIENCE < 20_000
    noise = MLPHead(3, out=4)
    shuffled = y[torch.randperm(600, generator=g)]
    assert train_head(noise, x[:400], shuffled[:400], x[400:], shuffled[400:], 800)["val_accuracy"] < 0.45
