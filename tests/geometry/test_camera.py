"""MeiCamera / PinholeCamera against OpenCV's cv2.omnidir (an independent implementation) and round trips."""

import cv2
import numpy as np
import pytest

from prinet.geometry import se3
from prinet.geometry.camera import MeiCamera, PinholeCamera, crop_affine

assert hasattr(cv2, "omnidir"), "needs opencv-contrib (cv2.omnidir)"


def random_cameras(n: int, seed: int) -> list[MeiCamera]:
    """Random asymmetric (fx != fy, cx != cy, non-square) cameras, xi spanning 0..3.5, plus the presets."""
    rng = np.random.default_rng(seed)
    cams = [MeiCamera.mmaud_left(), MeiCamera.mmaud_right()]
    for xi in np.linspace(0.0, 3.5, n):
        w, h = int(rng.integers(300, 1400)), int(rng.integers(200, 1000))
        f = rng.uniform(300, 2500) * (1 + xi) / 2
        cams.append(
            MeiCamera(
                xi=float(xi),
                fx=f,
                fy=f * rng.uniform(0.9, 1.1),
                cx=w / 2 + rng.uniform(-40, 40),
                cy=h / 2 + rng.uniform(-40, 40),
                k1=rng.uniform(-0.4, 0.4),
                k2=rng.uniform(-0.3, 0.4),
                p1=rng.uniform(-1e-3, 1e-3),
                p2=rng.uniform(-1e-3, 1e-3),
                width=w,
                height=h,
            )
        )
    return cams


CAMERAS = random_cameras(12, seed=7)
IDS = [f"xi={c.xi:.2f}" for c in CAMERAS]


def cv_project(cam: MeiCamera, pts: np.ndarray) -> np.ndarray:
    uv, _ = cv2.omnidir.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.xi, cam.D)
    return uv.reshape(-1, 2)


def random_points(rng: np.random.Generator, n: int) -> np.ndarray:
    dirs = rng.normal(size=(n, 3))
    return dirs * rng.uniform(0.1, 100.0, size=(n, 1))


@pytest.mark.parametrize("cam", CAMERAS, ids=IDS)
def test_project_matches_opencv(cam):
    pts = random_points(np.random.default_rng(1), 20000)
    uv, valid = cam.project(pts)
    ref = cv_project(cam, pts)
    # Keep to the part of the domain where the distortion polynomial is still in the calibrated range.
    m = pts[:, :2] / (pts[:, 2:] + cam.xi * np.linalg.norm(pts, axis=1, keepdims=True))
    sane = valid & (np.linalg.norm(m, axis=1) < 1.5)
    assert sane.sum() > 2000
    np.testing.assert_array_less(np.abs(uv - ref)[sane], 1e-9)


@pytest.mark.parametrize("cam", CAMERAS, ids=IDS)
def test_validity_is_the_mirror_and_fold_condition(cam):
    pts = random_points(np.random.default_rng(2), 5000)
    _, valid = cam.project(pts)
    zs = pts[:, 2] / np.linalg.norm(pts, axis=1)
    expected = zs + cam.xi > 0 if cam.xi <= 1 else zs > -1.0 / cam.xi
    np.testing.assert_array_equal(valid, expected)
    assert not np.any(np.isnan(cam.project(pts)[0]))


def test_invalid_points_are_flagged_not_nan():
    cam = MeiCamera.mmaud_left()
    pts = np.array([[0.0, 0.0, 0.0], [np.nan, 1.0, 1.0], [0.0, 0.0, -1.0], [1.0, 2.0, 3.0], [np.inf, 0, 1]])
    uv, valid = cam.project(pts)
    np.testing.assert_array_equal(valid, [False, False, False, True, False])
    assert np.all(np.isfinite(uv))


@pytest.mark.parametrize("cam", CAMERAS, ids=IDS)
def test_unproject_round_trip_and_opencv(cam):
    rng = np.random.default_rng(3)
    pix = rng.uniform([0, 0], [cam.width, cam.height], size=(20000, 2))
    rays, valid = cam.unproject(pix)
    assert valid.sum() > 1000
    np.testing.assert_allclose(np.linalg.norm(rays[valid], axis=1), 1.0, atol=1e-12)
    uv, ok = cam.project(rays[valid])
    assert ok.all()
    np.testing.assert_array_less(np.abs(uv - pix[valid]), 1e-9)  # project(unproject(uv)) <= 1e-9 px
    # OpenCV's undistortPoints returns the perspective plane (x/z, y/z) of the ray; compare rays in front.
    und = cv2.omnidir.undistortPoints(pix.reshape(-1, 1, 2), cam.K, cam.D, np.array([[cam.xi]]), np.eye(3))
    und = und.reshape(-1, 2)
    front = valid & (rays[:, 2] > 0.05)
    cv_rays = np.concatenate([und, np.ones((len(und), 1))], axis=1)
    cv_rays /= np.linalg.norm(cv_rays, axis=1, keepdims=True)
    # OpenCV runs a fixed 20 fixed-point iterations; where strong distortion keeps it from converging its
    # answer is not the inverse (its own reprojection misses the pixel). Compare where it did converge.
    cv_converged = np.abs(cv_project(cam, cv_rays) - pix).max(axis=1) < 1e-10
    assert (front & cv_converged).sum() > 0.5 * front.sum()
    front &= cv_converged
    cv_rays = cv_rays[front]
    angle = np.linalg.norm(cv_rays - rays[front], axis=1)  # chord = angle for tiny angles
    np.testing.assert_array_less(angle, 1e-9)
    # ... and both map back to the same raw pixel through OpenCV's own projection, to 1e-9 px.
    np.testing.assert_array_less(np.abs(cv_project(cam, rays[front]) - cv_project(cam, cv_rays)), 1e-9)


@pytest.mark.parametrize("cam", CAMERAS[:2] + CAMERAS[5:7], ids=IDS[:2] + IDS[5:7])
@pytest.mark.parametrize("rotated", [False, True])
def test_rectify_maps_match_opencv(cam, rotated):
    target = PinholeCamera(fx=310.0, fy=290.0, cx=330.5, cy=228.0, width=640, height=470)
    rect_from_cam = se3.pose_from_rotvec([0.1, -0.05, 0.2]) if rotated else np.eye(4)
    map_u, map_v = cam.rectify_maps(target, rect_from_cam)
    assert map_u.shape == (470, 640) and map_u.dtype == np.float32
    ref_u, ref_v = cv2.omnidir.initUndistortRectifyMap(
        cam.K,
        cam.D,
        np.array([[cam.xi]]),
        rect_from_cam[:3, :3],
        target.K,
        (640, 470),
        cv2.CV_32FC1,
        cv2.omnidir.RECTIFY_PERSPECTIVE,
    )
    inside = (map_u >= 0) & (ref_u >= 0)
    assert inside.mean() > 0.5
    # OpenCV stores float32 maps; the float64 values agree to float32 rounding (|x| < 4096 -> 2.5e-4 px).
    np.testing.assert_allclose(map_u[inside], ref_u[inside], atol=5e-4, rtol=0)
    np.testing.assert_allclose(map_v[inside], ref_v[inside], atol=5e-4, rtol=0)


def test_rectified_image_of_a_point_lands_where_the_pinhole_projects_it():
    cam = MeiCamera.mmaud_left()
    target = PinholeCamera.from_fov(120.0, 801, 601)
    map_u, map_v = cam.rectify_maps(target)
    p_cam = np.array([[3.0, -2.0, 10.0]])
    uv_raw, _ = cam.project(p_cam)
    uv_rect, _ = target.project(p_cam)
    c, r = np.round(uv_rect[0]).astype(int)
    # the map at the rectified pixel points (to within the pixel's footprint) at the raw projection
    assert abs(map_u[r, c] - uv_raw[0, 0]) < 3 and abs(map_v[r, c] - uv_raw[0, 1]) < 3


def test_pinhole_round_trip_and_crop_scale():
    cam = PinholeCamera(fx=500.0, fy=450.0, cx=320.3, cy=241.7, width=640, height=480)
    rng = np.random.default_rng(4)
    p = rng.uniform([-5, -5, 0.5], [5, 5, 50], size=(1000, 3))
    uv, valid = cam.project(p)
    assert valid.all()
    np.testing.assert_allclose(cam.unproject(uv, p[:, 2]), p, atol=1e-9)
    box, out_hw = np.array([100.0, 50.0, 180.0, 110.0]), (32, 48)
    crop = cam.crop_scale(box, out_hw)
    assert (crop.height, crop.width) == out_hw
    aff = crop_affine(box, out_hw)
    uv_crop, _ = crop.project(p)
    np.testing.assert_allclose(uv_crop, uv @ aff[:, :2].T + aff[:, 2], atol=1e-9)
    # box corners land on the crop's outer pixel edges
    np.testing.assert_allclose(aff @ [100.0, 50.0, 1.0], [-0.5, -0.5])
    np.testing.assert_allclose(aff @ [180.0, 110.0, 1.0], [47.5, 31.5])
    _, behind = cam.project([[0.0, 0.0, -1.0]])
    assert not behind[0]


def test_from_fov_and_scaled():
    cam = PinholeCamera.from_fov(90.0, 200, 100)
    uv, _ = cam.project([[1.0, 0.0, 1.0]])  # 45 deg right: the right image edge
    np.testing.assert_allclose(uv[0, 0], 199.5)
    mei = MeiCamera.mmaud_left()
    half = mei.scaled(0.5)
    assert (half.width, half.height) == (640, 480)
    p = np.array([[0.3, 0.2, 1.0]])
    np.testing.assert_allclose((half.project(p)[0] + 0.5) * 2 - 0.5, mei.project(p)[0], atol=1e-9)


def test_calib_dict_round_trip():
    cam = MeiCamera.mmaud_right()
    assert MeiCamera.from_dict(cam.to_dict()) == cam
    pin = PinholeCamera.from_fov(100.0, 64, 48)
    assert PinholeCamera.from_dict(pin.to_dict()) == pin
    with pytest.raises(ValueError, match="unknown key 'zeta'"):
        MeiCamera.from_dict({**cam.to_dict(), "zeta": 1.0})
    with pytest.raises(ValueError, match="missing key 'xi'"):
        MeiCamera.from_dict({k: v for k, v in cam.to_dict().items() if k != "xi"})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"fx": 0.0}, r"MeiCamera.fx: focal length must be > 0, found 0.0"),
        ({"fy": -3.0}, r"MeiCamera.fy: focal length must be > 0"),
        ({"xi": -0.1}, r"MeiCamera.xi: mirror parameter must be >= 0, found -0.1"),
        ({"k1": float("nan")}, r"MeiCamera.k1: expected a finite number"),
        ({"width": 0}, r"MeiCamera.width: expected a positive integer"),
    ],
)
def test_invalid_calibration(kwargs, match):
    base = MeiCamera.mmaud_left().to_dict()
    base.pop("model")
    with pytest.raises(ValueError, match=match):
        MeiCamera(**{**base, **kwargs})


def test_wrong_shapes():
    cam = MeiCamera.mmaud_left()
    with pytest.raises(ValueError, match=r"p_cam: expected shape \(\.\.\., 3\), found \(4, 2\)"):
        cam.project(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"uv: expected shape \(\.\.\., 2\)"):
        cam.unproject(np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"bbox: expected u1 > u0"):
        PinholeCamera.from_fov(90, 10, 10).crop_scale([5, 5, 5, 8], (4, 4))
