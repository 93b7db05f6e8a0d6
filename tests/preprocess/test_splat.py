"""3DPCS against the slow reference loop (exact equality), plus edge cases and the geometric tensor."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from prinet.geometry.camera import PinholeCamera
from prinet.preprocess.splat import CHANNELS, GeoConfig, geometric_tensor, splat_depth
from tests.reference.splat_loop import splat_loop

CAM = PinholeCamera(fx=40.0, fy=31.0, cx=17.3, cy=11.6, width=37, height=23)  # asymmetric, non-square


def check_against_reference(pts, cam, radius):
    out = splat_depth(pts, cam, radius)
    depth, sparse, dropped = splat_loop(pts, cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, radius)
    np.testing.assert_array_equal(out.depth, depth)
    np.testing.assert_array_equal(out.sparse_depth, sparse)
    np.testing.assert_array_equal(out.hits, depth > 0)
    assert out.dropped == dropped
    assert out.n_kept + sum(dropped.values()) == len(pts)
    assert out.depth.dtype == np.float32 and out.depth.shape == (cam.height, cam.width)


@st.composite
def point_sets(draw):
    n = draw(st.integers(0, 60))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-0.7, 0.7, n), rng.uniform(-0.6, 0.6, n), rng.uniform(-0.5, 3.0, n)])
    if n and draw(st.booleans()):  # ties: several points on the same pixel with the same depth
        pts[: n // 2] = pts[0]
    if n and draw(st.booleans()):  # depth-quantised: many equal depths on neighbouring pixels
        pts[:, 2] = np.round(pts[:, 2], 1)
    if n > 3 and draw(st.booleans()):
        pts[1, 0] = np.nan
        pts[2, 2] = np.inf
    return pts


@given(point_sets(), st.integers(0, 4))
def test_matches_reference_loop(pts, radius):
    check_against_reference(pts, CAM, radius)


def test_points_exactly_on_the_border_and_outside():
    cam = CAM
    z = 2.0
    # u = -0.5 (left edge, kept on col 0), u = W - 0.5 (right edge, outside), v likewise
    us = np.array([-0.5, cam.width - 0.5, cam.width - 0.5 - 1e-9, 0.0, 3.0])
    vs = np.array([0.0, 0.0, cam.height - 0.5 - 1e-9, -0.5, cam.height - 0.5])
    pts = np.column_stack([(us - cam.cx) / cam.fx * z, (vs - cam.cy) / cam.fy * z, np.full(5, z)])
    check_against_reference(pts, cam, 2)
    out = splat_depth(pts, cam, 0)
    assert out.dropped["outside_image"] == 2
    assert out.sparse_depth[0, 0] == np.float32(z)


def test_known_values_min_wins_and_square_footprint():
    cam = PinholeCamera(fx=10.0, fy=10.0, cx=5.0, cy=5.0, width=11, height=11)
    pts = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, 3.0], [0.5, 0.0, 1.0]])  # pixel (5,5) twice; (5, 10) once
    out = splat_depth(pts, cam, 1)
    assert out.sparse_depth[5, 5] == 3.0 and out.sparse_depth[5, 10] == 1.0
    assert out.depth[4, 4] == 3.0 and out.depth[6, 6] == 3.0 and out.depth[3, 5] == 0.0
    assert out.depth[5, 9] == 1.0 and out.depth[4, 10] == 1.0  # the nearer point wins where both reach
    assert out.hits.sum() == 9 + 6 - 0  # 3x3 around (5,5) and 3x2 around (5,10) clipped at the edge
    assert out.n_kept == 3


def test_empty_and_all_dropped():
    out = splat_depth(np.zeros((0, 3)), CAM, 3)
    assert not out.hits.any() and out.n_kept == 0 and sum(out.dropped.values()) == 0
    out = splat_depth(np.array([[0, 0, -1.0], [np.nan, 0, 1], [100.0, 0, 1]]), CAM, 3)
    assert out.dropped == {"non_finite": 1, "behind_camera": 1, "outside_image": 1}
    assert not out.depth.any()


def test_large_frame_matches_reference():
    cam = PinholeCamera(fx=600.0, fy=580.0, cx=330.0, cy=241.0, width=640, height=480)
    rng = np.random.default_rng(5)
    pts = rng.uniform([-4, -3, 1], [4, 3, 9], size=(3000, 3))
    check_against_reference(pts, cam, 3)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((np.zeros((5, 2)), CAM, 1), r"points_cam: expected shape \(N, 3\), found \(5, 2\)"),
        ((np.zeros((5, 3)), CAM, -1), r"radius: expected a non-negative integer \(pixels\), found -1"),
        ((np.zeros((5, 3)), CAM, 1.5), r"radius: expected a non-negative integer"),
    ],
)
def test_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        splat_depth(*args)


def test_geometric_tensor_channels_and_normalisation():
    full = PinholeCamera(fx=300.0, fy=280.0, cx=319.5, cy=239.5, width=640, height=480)
    box = np.array([100.0, 60.0, 164.0, 108.0])
    crop = full.crop_scale(box, (24, 32))
    pts = np.array([[(130 - full.cx) / full.fx * 20, (80 - full.cy) / full.fy * 20, 20.0]])
    geo = geometric_tensor(pts, crop, GeoConfig(radius=1, max_depth_m=100.0), full_camera=full)
    assert geo.tensor.shape == (5, 24, 32) and geo.channels == CHANNELS and geo.tensor.dtype == np.float32
    depth, u, v, hit, sparse = geo.tensor
    assert depth.max() == pytest.approx(0.2) and hit.sum() == 9 and (sparse > 0).sum() == 1
    np.testing.assert_array_equal(depth > 0, hit > 0)
    # u/v hold the full-image position: crop pixel (col, row) -> full pixel through crop_affine's inverse
    col = np.arange(32)
    u_full = (col + 0.5) * (64 / 32) + 100
    np.testing.assert_allclose(u[0], 2 * u_full / 639 - 1, atol=1e-6)
    row = np.arange(24)
    np.testing.assert_allclose(v[:, 0], 2 * ((row + 0.5) * 2 + 60) / 479 - 1, atol=1e-6)
    # the full camera's own tensor spans exactly [-1, 1]
    g_full = geometric_tensor(pts, full, GeoConfig(channels=("u", "v", "depth")))
    assert g_full.tensor[0].min() == -1 and g_full.tensor[0].max() == 1 and g_full.tensor[1].max() == 1


def test_geo_config_validation():
    with pytest.raises(ValueError, match="GeoConfig.channels"):
        GeoConfig(channels=("depth", "normals"))
    with pytest.raises(ValueError, match="max_depth_m"):
        GeoConfig(max_depth_m=0.0)
