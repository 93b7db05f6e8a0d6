"""Batch validation, device moves, the random example batch, and ModelConfig / profiles."""

import dataclasses

import pytest
import torch

from prinet.config import ConfigError, from_dict, load_yaml, to_dict
from prinet.models import Batch, ModelConfig, build_model, example_batch
from prinet.profiles import model_profile

CFG = model_profile("quick")


def test_example_batch_is_seeded_and_consistent():
    a, b, c = example_batch(CFG, 3, seed=0), example_batch(CFG, 3, seed=0), example_batch(CFG, 3, seed=1)
    unset = {
        "index",
        "image_feature",
        "class_id",
    }  # set by the training loaders and the trainer, not an input
    assert all(getattr(a, name) is None for name in unset)
    assert all(
        torch.equal(getattr(a, f.name), getattr(b, f.name))
        for f in dataclasses.fields(a)
        if f.name not in unset
    )
    assert a.box_px.shape == (3, 2, 4) and (a.box_px[:, 0, 0] >= a.box_px[:, 1, 0]).all()  # disparity >= 0
    assert not torch.equal(a.left, c.left)
    assert a.left.shape == (3, 3, 64, 64) and a.geo.shape == (3, 5, 64, 64) and a.points.shape == (3, 256, 3)
    assert a.batch_size == 3
    top_left, bottom_right, center, wh = a.bbox.split(2, dim=1)  # eq. (6) layout
    torch.testing.assert_close(center, (top_left + bottom_right) / 2)
    torch.testing.assert_close(wh, bottom_right - top_left)
    assert (wh >= 0).all() and (a.bbox >= 0).all() and (a.bbox <= 1).all()
    assert ((a.n_points >= 1) & (a.n_points <= 256)).all()
    for i, n in enumerate(a.n_points.tolist()):
        assert (a.points[i, n:] == 0).all() and (a.points[i, :n, 2] >= 5).all()
    assert example_batch(CFG, 2, with_target=False).target is None


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        (
            "left",
            torch.rand(2, 1, 8, 8),
            r"Batch.left: expected shape \(B, 3, \*, \*\), found \(2, 1, 8, 8\)",
        ),
        ("bbox", torch.rand(2, 4), r"Batch.bbox: expected shape \(B, 8\), found \(2, 4\)"),
        ("geo", torch.rand(2, 8, 8), r"Batch.geo: expected shape \(B, \*, \*, \*\)"),
        ("points", torch.rand(2, 5, 4), r"Batch.points: expected shape \(B, \*, 3\)"),
        ("target", torch.rand(3, 3), "disagree on the batch size"),
        ("left", torch.zeros(2, 3, 8, 8, dtype=torch.uint8), "Batch.left: expected a floating-point dtype"),
        ("n_points", torch.ones(2), "Batch.n_points: expected an integer dtype"),
        ("bbox", [[0.0] * 8] * 2, "Batch.bbox: expected a torch.Tensor, found list"),
    ],
)
def test_batch_rejects_bad_fields(field, value, message):
    fields = {
        "left": torch.rand(2, 3, 8, 8),
        "points": torch.rand(2, 5, 3),
        "n_points": torch.ones(2, dtype=torch.long),
    }
    fields[field] = value
    with pytest.raises(ValueError, match=message):
        Batch(**fields)


def test_batch_pairs_and_stereo_shapes():
    with pytest.raises(ValueError, match="Batch.points: needs Batch.n_points"):
        Batch(points=torch.rand(2, 5, 3))
    assert Batch(n_points=torch.tensor([0, 3])).batch_size == 2  # the count alone: the empty-view flag
    with pytest.raises(ValueError, match="Batch.right: expected the shape of Batch.left"):
        Batch(left=torch.rand(2, 3, 8, 8), right=torch.rand(2, 3, 8, 9))
    with pytest.raises(ValueError, match="every field is None"):
        _ = Batch().batch_size


def test_batch_to_device_copies_every_field():
    batch = example_batch(CFG, 2)
    batch = dataclasses.replace(
        batch, index=torch.tensor([3, 1]), image_feature=torch.rand(2, 128), class_id=torch.tensor([0, -1])
    )
    moved = batch.to("cpu")
    assert isinstance(moved, Batch)
    for f in dataclasses.fields(batch):
        assert torch.equal(getattr(moved, f.name), getattr(batch, f.name))
    assert Batch(left=torch.rand(1, 3, 4, 4)).to(torch.device("meta")).left.device.type == "meta"


def test_geo_channel_mismatch_is_reported():
    model = build_model("depth_only", CFG)
    batch = dataclasses.replace(example_batch(CFG, 2), geo=torch.rand(2, 3, 64, 64))
    with pytest.raises(ValueError, match="expects 5 channels .*geo_channels.*found 3"):
        model(batch)
    model3 = build_model("depth_only", model_profile("quick", geo_channels=3))
    assert model3.eval()(batch).shape == (2, 3)


def test_profiles_differ_only_in_input_sizes_and_the_options_table1_lacks():
    paper, quick = model_profile("paper"), model_profile("quick")
    assert paper.crop_hw == paper.depth_hw == (224, 224) and paper.latent_dim == 32
    assert quick.crop_hw == quick.depth_hw == (64, 64) and quick.latent_dim == 32
    diff = {
        f.name for f in dataclasses.fields(ModelConfig) if getattr(paper, f.name) != getattr(quick, f.name)
    }
    assert diff == {
        "crop_hw",
        "depth_hw",
        "max_points",
        "depth_dropout",
        "stereo_box",
        "geo_stats",
        "depth_prior",
        "gated_base",
        "empty_fallback",
        "box_prior",
        "fill_black",
    }
    assert (paper.image_dropout, paper.depth_dropout) == (0.3, 0.2)  # Table I
    assert not paper.stereo_box and not paper.geo_stats and not paper.depth_prior and not paper.gated_base
    assert quick.depth_dropout == 0.0 and quick.stereo_box and quick.geo_stats  # docs/accuracy.md
    assert quick.depth_prior and quick.gated_base and quick.empty_fallback and quick.box_prior
    assert not paper.empty_fallback and not paper.box_prior
    assert model_profile("quick", latent_dim=8).latent_dim == 8
    with pytest.raises(ValueError, match="unknown 'fast'"):
        model_profile("fast")
    with pytest.raises(ValueError, match="unknown key 'lr'"):
        model_profile("quick", lr=1e-4)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("latent_dim", 0),
        ("geo_channels", 0),
        ("crop_hw", (16, 64)),
        ("max_points", 0),
        ("image_dropout", 1.0),
    ],
)
def test_model_config_validation(field, value):
    with pytest.raises(ValueError, match=f"ModelConfig.{field}"):
        ModelConfig(**{field: value})


def test_model_config_round_trips_through_strict_yaml(tmp_path):
    cfg = model_profile("quick", pretrained="imagenet", variant="prinet")
    assert from_dict(ModelConfig, to_dict(cfg)) == cfg
    path = tmp_path / "model.yaml"
    path.write_text("latent_dim: 16\ncrop_hw: [96, 128]\npretrained: null\n")
    assert load_yaml(ModelConfig, path) == ModelConfig(latent_dim=16, crop_hw=(96, 128))
    path.write_text("latent_dims: 16\n")
    with pytest.raises(ConfigError, match="unknown key 'latent_dims'"):
        load_yaml(ModelConfig, path)
