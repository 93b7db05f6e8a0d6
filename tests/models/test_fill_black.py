"""``fill_black``: the stereo encoder reads a crop's all-black pixels (Table II's occlusion squares) as missing and
fills them with the crop's mean colour (not in the paper)."""

import dataclasses

import numpy as np
import pytest
import torch

from prinet.models import ModelConfig, build_model, example_batch
from prinet.models.config import TABLE_I
from prinet.models.encoders import fill_black
from prinet.preprocess.dataset import CacheDataset
from prinet.preprocess.roi import occlusion_squares

CFG = ModelConfig(crop_hw=(64, 64), depth_hw=(64, 64), max_points=16)


def _crops(batch_size: int = 3, seed: int = 0) -> torch.Tensor:
    """Crops with no black pixel (every value in [0.1, 1])."""
    g = torch.Generator().manual_seed(seed)
    return 0.1 + 0.9 * torch.rand(batch_size, 3, 64, 64, generator=g)


def test_a_crop_without_a_black_pixel_is_returned_unchanged():
    crops = _crops()
    crops[0, 0, 5, 5] = 0.0  # black in one channel only: a colour, not a missing pixel
    assert torch.equal(fill_black(crops), crops)


def test_the_black_pixels_take_the_mean_colour_of_the_rest_of_their_crop():
    crops = _crops()
    black = torch.zeros(64, 64, dtype=torch.bool)
    black[10:30, 20:40] = True
    occluded = crops.clone()
    occluded[1][:, black] = 0.0
    filled = fill_black(occluded)
    # a slow reference: per channel, the mean over the pixels that are not black
    expected = occluded[1].clone()
    for c in range(3):
        expected[c][black] = occluded[1][c][~black].mean()
    torch.testing.assert_close(filled[1], expected)
    assert torch.equal(filled[0], crops[0]) and torch.equal(filled[2], crops[2])  # the other crops untouched


def test_an_all_black_crop_stays_finite():
    out = fill_black(torch.zeros(2, 3, 32, 32))
    assert torch.isfinite(out).all() and torch.equal(out, torch.zeros(2, 3, 32, 32))


@pytest.mark.parametrize("variant", ["image_only", "prinet", "simple_concat"])
def test_a_model_reads_an_occluded_crop_as_the_crop_painted_with_its_mean(variant):
    """What the evaluation's occlusion does (``CacheDataset._occlude``: a black square) and the same square
    painted by hand in the crop's mean colour give the same output; without the option they differ."""
    batch = example_batch(CFG, batch_size=3)
    batch = dataclasses.replace(batch, n_points=torch.zeros(3, dtype=torch.long))  # PRI-Net answers with y^c
    left, right = _crops(3, 1), _crops(3, 2)
    rng = np.random.default_rng(0)
    fields = {"left": left.numpy().copy(), "right": right.numpy().copy()}
    for row in range(3):
        CacheDataset._occlude(row, fields, rng, 40.0, 1)  # one 40-px square (at 224 px) per crop
    occluded = dataclasses.replace(
        batch, left=torch.from_numpy(fields["left"]), right=torch.from_numpy(fields["right"])
    )
    painted = dataclasses.replace(batch, left=fill_black(occluded.left), right=fill_black(occluded.right))
    assert not torch.equal(painted.left, occluded.left)  # the squares were there
    for fill in (True, False):
        torch.manual_seed(0)
        model = build_model(variant, dataclasses.replace(CFG, fill_black=fill)).eval()
        with torch.no_grad():
            same = torch.allclose(model(occluded), model(painted), atol=1e-6)
        assert same is fill


def test_the_masked_full_image_keeps_its_black():
    model = build_model("image_only_masked_full", CFG)
    assert model.image_encoder.fill_black is False
    assert build_model("image_only", CFG).image_encoder.fill_black is True


def test_the_paper_profile_and_table_i_have_no_fill():
    assert TABLE_I.fill_black is False
    assert build_model("prinet").image_encoder.fill_black is False  # no config: Table I
    assert ModelConfig().fill_black is True


def test_the_squares_are_the_only_black_in_an_occluded_crop():
    """The occlusion squares are exactly the pixels the fill reads as missing."""
    crops = _crops(1).numpy()
    mask = occlusion_squares((64, 64), 40.0, 1, np.random.default_rng(3))
    crops[0][:, mask] = 0.0
    missing = torch.from_numpy(crops).amax(dim=1)[0] == 0
    assert torch.equal(missing, torch.from_numpy(mask))
