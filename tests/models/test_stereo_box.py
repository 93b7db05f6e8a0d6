"""``stereo_box``: the box MLP reads the disparity of the left and right detector boxes (not in the paper)."""

import dataclasses

import pytest
import torch

from prinet.models import Batch, ModelConfig, build_model, example_batch
from prinet.models.encoders import ImageEncoder, box_disparity
from tests.models.test_table1_param_counts import linear

CFG = ModelConfig(crop_hw=(64, 64), depth_hw=(64, 64), max_points=16)


def test_box_disparity_is_the_shift_of_the_box_centres_in_pixels():
    # left box centred at u = 105, right one at u = 102.5 (the UAV sits further left in the right view)
    boxes = torch.tensor([[[100.0, 40.0, 110.0, 50.0], [98.0, 40.0, 107.0, 50.0]]])
    assert box_disparity(boxes).tolist() == [[2.5]]


@pytest.mark.parametrize(
    "variant", ["image_only", "prinet", "prinet_gated", "simple_concat", "prinet_pointnet"]
)
def test_one_more_box_input_and_the_boxes_read(variant):
    plain, stereo = (build_model(variant, dataclasses.replace(CFG, stereo_box=s)) for s in (False, True))
    extra = sum(p.numel() for p in stereo.parameters()) - sum(p.numel() for p in plain.parameters())
    assert extra == linear(9, 64) - linear(8, 64) == 64
    assert "box_px" in stereo.input_fields and "box_px" not in plain.input_fields
    batch = example_batch(stereo.cfg, batch_size=3)
    # empty depth views: under the switch the image branch answers, so the box disparity reaches the output
    batch = dataclasses.replace(batch, n_points=torch.zeros(3, dtype=torch.long))
    shift = torch.tensor([[[0.0, 0, 0, 0], [-2.0, 0, -2.0, 0]]])  # 2 px more disparity
    moved = dataclasses.replace(batch, box_px=batch.box_px + shift)
    stereo.eval()
    with torch.no_grad():
        assert not torch.allclose(stereo(batch), stereo(moved))  # the disparity reaches the output
        with pytest.raises(ValueError, match="Batch.box_px is None"):
            stereo(dataclasses.replace(batch, box_px=None))


def test_strategies_without_a_box_ignore_it_and_the_encoder_refuses_it_alone():
    for variant in ("image_only_roi", "image_only_masked_full"):
        model = build_model(variant, dataclasses.replace(CFG, stereo_box=True))
        assert "box_px" not in model.input_fields
    with pytest.raises(ValueError, match="stereo_box: needs the box vector and both views"):
        ImageEncoder(views=1, use_bbox=False, stereo_box=True)


def test_batch_checks_the_new_fields():
    batch = example_batch(CFG, batch_size=2)
    with pytest.raises(ValueError, match=r"Batch.box_px: expected shape \(B, 2, 4\)"):
        dataclasses.replace(batch, box_px=torch.zeros(2, 4))
    with pytest.raises(ValueError, match="Batch.index: expected an integer dtype"):
        dataclasses.replace(batch, index=torch.zeros(2))
    with pytest.raises(ValueError, match="disagree on the batch size"):
        dataclasses.replace(batch, image_feature=torch.zeros(3, 128))
    assert isinstance(dataclasses.replace(batch, index=torch.tensor([4, 1])), Batch)
