"""Target spaces: exact round trips, the ray frame's geometry, and the paper's LiDAR-frame standardisation."""

import numpy as np
import pytest
import torch

from prinet.config import from_dict, to_dict
from prinet.geometry.camera import PinholeCamera
from prinet.geometry.se3 import pose_from_rotvec, transform_points
from prinet.preprocess.roi import box_vector
from prinet.train.targets import TargetSpace

CAMERA = PinholeCamera(fx=180.0, fy=150.0, cx=170.0, cy=110.0, width=320, height=240)  # fx != fy, cx != cy
RECT_FROM_LIDAR = pose_from_rotvec([0.3, -1.2, 0.4], [0.1, -0.2, 0.05])


def boxes_and_positions(n=64, seed=0):
    """Boxes around the projections of random rect-frame points, and those points in the LiDAR frame."""
    rng = np.random.default_rng(seed)
    pos_rect = np.stack([rng.uniform(-15, 15, n), rng.uniform(-10, 10, n), rng.uniform(5, 40, n)], axis=1)
    uv, _ = CAMERA.project(pos_rect)
    half = rng.uniform(1, 6, size=(n, 1))
    bbox = np.stack([box_vector(np.r_[c - h, c + h], (240, 320)) for c, h in zip(uv, half)])
    return bbox, transform_points(np.linalg.inv(RECT_FROM_LIDAR), pos_rect), pos_rect


@pytest.mark.parametrize("kind", ["lidar", "ray"])
def test_encode_decode_round_trip(kind):
    bbox, pos_lidar, _ = boxes_and_positions()
    space = TargetSpace.fit(kind, pos_lidar, bbox, CAMERA, RECT_FROM_LIDAR)
    y = space.encode(torch.from_numpy(pos_lidar), torch.from_numpy(bbox))
    torch.testing.assert_close(y.mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-9, rtol=0)
    back = space.decode(y, torch.from_numpy(bbox))
    np.testing.assert_allclose(back.numpy(), pos_lidar, atol=1e-9)
    assert from_dict(TargetSpace, to_dict(space)) == space


def test_ray_space_is_depth_and_offset_from_the_box_ray():
    bbox, pos_lidar, pos_rect = boxes_and_positions()
    space = TargetSpace(
        "ray",
        (0.0, 0.0, 0.0),
        (1.0, 1.0, 1.0),
        tuple(RECT_FROM_LIDAR.ravel()),
        (CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy, 320.0, 240.0),
    )
    y = space.encode(torch.from_numpy(pos_lidar), torch.from_numpy(bbox)).numpy()
    np.testing.assert_allclose(y[:, 2], pos_rect[:, 2], rtol=1e-9)  # the camera depth
    # the boxes were drawn around the points' projections: no offset from the ray (float32 box vectors)
    np.testing.assert_allclose(y[:, :2], 0.0, atol=1e-5 * pos_rect[:, 2].max())
    # a point moved sideways by 0.5 m at the same depth shows up as that offset
    shifted = transform_points(np.linalg.inv(RECT_FROM_LIDAR), pos_rect + [0.5, -0.25, 0.0])
    y2 = space.encode(torch.from_numpy(shifted), torch.from_numpy(bbox)).numpy()
    np.testing.assert_allclose(y2 - y, np.tile([0.5, -0.25, 0.0], (len(y), 1)), atol=1e-9)
    fitted = TargetSpace.fit("ray", pos_lidar, bbox, CAMERA, RECT_FROM_LIDAR)
    assert fitted.std[0] == fitted.std[1] == fitted.std[2] == pytest.approx(pos_rect[:, 2].std())


def test_lidar_space_is_the_per_axis_standardisation():
    bbox, pos_lidar, _ = boxes_and_positions()
    space = TargetSpace.fit("lidar", pos_lidar, bbox, CAMERA, RECT_FROM_LIDAR)
    np.testing.assert_allclose(space.mean, pos_lidar.mean(0), atol=1e-9)
    np.testing.assert_allclose(space.std, pos_lidar.std(0), atol=1e-9)
    y = space.encode(torch.from_numpy(pos_lidar), torch.from_numpy(bbox)).numpy()
    np.testing.assert_allclose(y, (pos_lidar - pos_lidar.mean(0)) / pos_lidar.std(0), atol=1e-9)


def test_a_constant_axis_gets_std_one():
    bbox, pos_lidar, _ = boxes_and_positions()
    pos_lidar[:, 1] = 2.5  # e.g. a fixed height
    space = TargetSpace.fit("lidar", pos_lidar, bbox, CAMERA, RECT_FROM_LIDAR)
    assert space.std[1] == 1.0 and space.mean[1] == pytest.approx(2.5)


def test_bad_space_is_refused():
    with pytest.raises(ValueError, match="expected one of"):
        TargetSpace("camera", (0, 0, 0), (1, 1, 1))
    with pytest.raises(ValueError, match="positive stds"):
        TargetSpace("ray", (0, 0, 0), (1, 0, 1))
    with pytest.raises(ValueError, match="missing required key 'mean'"):
        from_dict(TargetSpace, {"kind": "ray"}, "run/best.ckpt")
