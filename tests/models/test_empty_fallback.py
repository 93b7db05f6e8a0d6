"""``ModelConfig.empty_fallback``: a model that knows its depth view is empty does not read the depth branch there."""

import dataclasses

import torch

from prinet.deploy.engine import EdgePart, ServerPart, bbox_from_centre
from prinet.models import ModelConfig, build_model, example_batch
from prinet.train.targets import TargetSpace

CFG = ModelConfig(crop_hw=(64, 64), depth_hw=(64, 64), max_points=16)


def emptied(batch, rows):
    """``batch`` with the depth views of ``rows`` reported empty (``n_points`` 0)."""
    n = batch.n_points.clone()
    n[rows] = 0
    return dataclasses.replace(batch, n_points=n)


def test_prinet_answers_y_l_where_the_view_holds_a_point_and_the_image_plus_residual_where_not():
    torch.manual_seed(0)
    model = build_model("prinet", CFG).eval()
    batch = emptied(example_batch(CFG, 4, seed=3), [1, 3])
    with torch.no_grad():
        latent = model.encode(batch)
        out = model.regress(latent)
        residual = model.regressor.residual(latent.z)
    assert torch.equal(latent.seen, torch.tensor([True, False, True, False]))
    assert torch.equal(latent.base[[0, 2]], latent.y_depth[[0, 2]])
    assert torch.equal(latent.base[[1, 3]], latent.y_img[[1, 3]])
    assert torch.equal(out[[0, 2]], latent.y_depth[[0, 2]])  # no residual on y^l
    torch.testing.assert_close(out[[1, 3]], latent.y_img[[1, 3]] + residual[[1, 3]])
    assert residual[[1, 3]].abs().min() > 0
    # the flag is an input of the edge part, and the server part takes it back from the wire
    assert "n_points" in EdgePart(model).fields
    part = ServerPart(model, TargetSpace("ray", (0.0, 0.0, 20.0), (5.0, 5.0, 5.0))).eval()
    box = batch.bbox[:, 4:6]
    with torch.no_grad():
        served = part(latent.z, latent.base, box, ~latent.seen)
    torch.testing.assert_close(served, part.target_space.decode(out, bbox_from_centre(box)))


def test_depth_only_answers_the_training_mean_on_an_empty_view():
    torch.manual_seed(0)
    model = build_model("depth_only", CFG).eval()
    batch = example_batch(CFG, 4, seed=3)
    with torch.no_grad():
        before = model(batch)
        after = model(emptied(batch, [2]))
    assert torch.equal(after[2], torch.zeros(3))  # 0 in the standardised target space: the training mean
    assert torch.equal(after[[0, 1, 3]], before[[0, 1, 3]])
    assert not torch.equal(before[2], torch.zeros(3))


def test_without_the_fallback_the_models_read_no_count():
    cfg = dataclasses.replace(CFG, empty_fallback=False)
    for name in ("prinet", "depth_only"):
        model = build_model(name, cfg).eval()
        assert "n_points" not in model.input_fields
        batch = example_batch(cfg, 2, seed=1)
        with torch.no_grad():
            assert torch.equal(model(batch), model(emptied(batch, [0])))
