"""Geometric baselines on hand-made clouds: the nearest compact cluster wins over a farther wall, empty views
fall back to box_fit and are counted, and positions go back to the LiDAR frame exactly."""

import numpy as np
import pytest

from prinet.geometry.camera import PinholeCamera
from prinet.geometry.se3 import invert, pose_from_rotvec, transform_points
from prinet.preprocess.roi import box_vector
from prinet.train.baselines import BoxFit, LidarCluster, box_rays, nearest_compact_cluster

CAMERA = PinholeCamera(fx=180.0, fy=150.0, cx=170.0, cy=110.0, width=320, height=240)
RECT_FROM_LIDAR = pose_from_rotvec([0.2, -1.0, 0.3], [0.1, -0.2, 0.05])


def box_around(pos_rect: np.ndarray, size_m: float = 0.6) -> np.ndarray:
    """The box vector of a drone of ``size_m`` at rect-frame position ``pos_rect``."""
    uv, _ = CAMERA.project(pos_rect[None])
    half = 0.5 * size_m * CAMERA.fx / pos_rect[2]
    return box_vector(np.r_[uv[0] - half, uv[0] + half], (CAMERA.height, CAMERA.width))


def drone_points(centre: np.ndarray, rng, n=6, spread=0.15) -> np.ndarray:
    return centre + rng.uniform(-spread, spread, size=(n, 3))


def wall_points(depth: float, rng, spacing=0.3) -> np.ndarray:
    """A 6 m x 6 m wall at z = depth (wider than any drone), scanned on a jittered grid."""
    g = np.arange(-3.0, 3.0 + 1e-9, spacing)
    xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2) + rng.uniform(-0.03, 0.03, (len(g) ** 2, 2))
    return np.c_[xy, np.full(len(xy), depth)]


def pad(points_list, p=512):
    out = np.zeros((len(points_list), p, 3), np.float32)
    n = np.array([len(x) for x in points_list])
    for i, pts in enumerate(points_list):
        out[i, : len(pts)] = pts
    return out, n


def test_cluster_picked_over_a_farther_wall():
    rng = np.random.default_rng(0)
    drone = np.array([0.5, -0.3, 12.0])
    pts = np.concatenate([wall_points(20.0, rng), drone_points(drone, rng)])
    members = nearest_compact_cluster(pts, link_m=0.5, max_extent_m=2.0)
    assert len(members) == 6
    np.testing.assert_allclose(np.median(members, axis=0), drone, atol=0.15)


def test_a_wall_alone_is_not_a_drone():
    rng = np.random.default_rng(1)
    assert nearest_compact_cluster(wall_points(20.0, rng), link_m=0.5, max_extent_m=2.0) is None


def test_nearer_of_two_drones():
    rng = np.random.default_rng(2)
    near, far = np.array([0.0, 0.0, 8.0]), np.array([1.0, 0.0, 15.0])
    members = nearest_compact_cluster(
        np.concatenate([drone_points(far, rng), drone_points(near, rng)]), 0.5, 2.0
    )
    np.testing.assert_allclose(np.median(members, axis=0), near, atol=0.15)


def fitted(rng):
    """lidar_cluster fitted on 40 drones at 5-40 m (with walls behind some of them)."""
    centres = np.stack([rng.uniform(-4, 4, 40), rng.uniform(-3, 3, 40), rng.uniform(5, 40, 40)], axis=1)
    clouds = [
        np.concatenate([drone_points(c, rng), wall_points(c[2] + 10, rng)]) if i % 2 else drone_points(c, rng)
        for i, c in enumerate(centres)
    ]
    points, n = pad(clouds)
    bbox = np.stack([box_around(c) for c in centres])
    target = transform_points(invert(RECT_FROM_LIDAR), centres)
    return LidarCluster(BoxFit(CAMERA, RECT_FROM_LIDAR)).fit(points, n, bbox, target)


def test_positions_round_trip_to_the_lidar_frame():
    rng = np.random.default_rng(3)
    est = fitted(rng)
    assert abs(est.range_offset_m) < 0.1  # points spread evenly around the centre: no bias to learn
    est.range_offset_m = 0.0
    centre = np.array([1.0, -2.0, 17.0])
    points, n = pad([np.repeat(centre[None], 3, axis=0)])  # every point on the centre
    pred, reason = est.predict(points, n, box_around(centre)[None])
    assert reason.tolist() == [-1]
    np.testing.assert_allclose(
        transform_points(RECT_FROM_LIDAR, pred)[0], centre, atol=1e-5
    )  # float32 points


def test_empty_view_falls_back_to_box_fit_and_is_counted():
    rng = np.random.default_rng(4)
    est = fitted(rng)
    centres = [np.array([0.0, 1.0, 10.0]), np.array([2.0, 0.0, 25.0]), np.array([-1.0, 0.5, 30.0])]
    clouds = [drone_points(centres[0], rng), np.zeros((0, 3)), wall_points(30.0, rng)]
    points, n = pad(clouds)
    bbox = np.stack([box_around(c) for c in centres])
    pred, reason = est.predict(points, n, bbox)
    assert reason.tolist() == [-1, 0, 1]  # found, no_points, no_compact_cluster
    np.testing.assert_allclose(pred[1:], est.fallback.predict(bbox[1:]))


def test_box_fit_recovers_range_and_bearing():
    """Drones of one size: log-depth is exactly linear in log-size (slope -1); bearing is the box ray."""
    rng = np.random.default_rng(5)
    centres = np.stack([rng.uniform(-5, 5, 50), rng.uniform(-4, 4, 50), rng.uniform(5, 40, 50)], axis=1)
    bbox = np.stack([box_around(c) for c in centres])
    target = transform_points(invert(RECT_FROM_LIDAR), centres)
    fit = BoxFit(CAMERA, RECT_FROM_LIDAR).fit(bbox, target)
    assert fit.coef[1] == pytest.approx(-1.0, abs=1e-5)
    np.testing.assert_allclose(fit.predict(bbox), target, atol=1e-4)  # float32 box vectors
    rays = box_rays(bbox, CAMERA)
    np.testing.assert_allclose(rays, centres / np.linalg.norm(centres, axis=1, keepdims=True), atol=1e-5)


def test_box_fit_needs_data():
    with pytest.raises(ValueError, match="at least 2"):
        BoxFit(CAMERA, RECT_FROM_LIDAR).fit(np.zeros((1, 8)), np.zeros((1, 3)))
