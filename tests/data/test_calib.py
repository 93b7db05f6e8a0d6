import numpy as np
import pytest
import yaml

from prinet.data.calib import (
    avia_up_mounting,
    calib_to_dict,
    default_calib,
    read_calib,
    stereo_baseline_m,
    write_calib,
)
from prinet.geometry.camera import MeiCamera


def test_calib_round_trips_exactly(tmp_path):
    calib = default_calib(scale=0.25)
    write_calib(tmp_path / "calib.yaml", calib)
    back = read_calib(tmp_path / "calib.yaml")
    assert back.left.camera == MeiCamera.mmaud_left().scaled(0.25)
    assert back.right.camera == MeiCamera.mmaud_right().scaled(0.25)
    for side in ("left", "right"):
        np.testing.assert_array_equal(back.camera(side).cam_from_lidar, calib.camera(side).cam_from_lidar)
        np.testing.assert_array_equal(back.camera(side).rect_from_cam, np.eye(4))
        assert back.camera(side).rectified == calib.camera(side).rectified
    assert back.image_size == (240, 320) and back.lidar_names == ("livox_avia", "lidar_360")
    assert back.radar == "radar_enhance_pcl" and "NOT official" in back.note
    assert stereo_baseline_m(back) == pytest.approx(0.178)


def test_default_rectified_view_is_120_degrees_about_the_axis():
    rect = default_calib().left.rectified
    assert (rect.width, rect.height) == (1280, 960)
    assert 2 * np.degrees(np.arctan((rect.width / 2) / rect.fx)) == pytest.approx(120.0)


def test_avia_mounting_looks_up():
    lidar_from_avia = avia_up_mounting()
    np.testing.assert_allclose(lidar_from_avia[:3, :3] @ [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda d: d.update(extra=1), "unknown key 'extra'"),
        (lambda d: d["cameras"]["left"].pop("cam_from_lidar"), "cameras.left: missing key 'cam_from_lidar'"),
        (
            lambda d: d["cameras"]["right"].update(cam_from_lidar=[[1, 0, 0]]),
            "cameras.right.cam_from_lidar: expected a 4x4",
        ),
        (lambda d: d["cameras"]["left"].update(bogus=2.0), "unknown key 'bogus'"),
        (lambda d: d.update(format="other"), "expected format 'prinet-calib-1'"),
        (lambda d: d["lidars"].update(x={"pose": 1}), "lidars.x: expected exactly"),
    ],
)
def test_bad_calib_is_one_clear_error(tmp_path, edit, match):
    data = calib_to_dict(default_calib())
    edit(data)
    path = tmp_path / "calib.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match=match) as info:
        read_calib(path)
    assert str(path) in str(info.value)
