import numpy as np
import pytest

from prinet.geometry.camera import MeiCamera, PinholeCamera
from prinet.preprocess.rectify import Rectifier
from prinet.preprocess.roi import RoiConfig, box_vector, crop_box, mask_outside_box, occlusion_squares


def test_box_vector_is_equation_6_normalised():
    b = box_vector([100.0, 50.0, 140.0, 70.0], (480, 640))
    expected = [100 / 640, 50 / 480, 140 / 640, 70 / 480, 120 / 640, 60 / 480, 40 / 640, 20 / 480]
    np.testing.assert_allclose(b, expected, rtol=1e-6)
    assert b.dtype == np.float32 and b.shape == (8,)


def test_crop_box_context_min_size_and_square():
    cfg = RoiConfig(crop_hw=(64, 64), context=2.0, min_size_px=16.0, square=True)
    np.testing.assert_allclose(
        crop_box([100, 100, 110, 104], cfg), [95, 92, 115, 112]
    )  # 20 x 20 about (105, 102)
    np.testing.assert_allclose(crop_box([100, 100, 102, 101], cfg), [93, 92.5, 109, 108.5])  # min 16
    rect = RoiConfig(context=1.0, min_size_px=1.0, square=False)
    np.testing.assert_allclose(crop_box([0, 0, 10, 4], rect), [0, 0, 10, 4])
    with pytest.raises(ValueError, match="u1 > u0"):
        crop_box([5, 0, 5, 4], cfg)


def test_mask_outside_box_keeps_pixel_centres_inside():
    img = np.full((10, 12, 3), 200, np.uint8)
    out = mask_outside_box(img, [2.0, 3.0, 5.0, 4.5])  # columns 2..5, rows 3..4
    assert out[3:5, 2:6].min() == 200 and out.sum() == 200 * 3 * 2 * 4
    assert img.min() == 200  # input untouched


def test_occlusion_squares_scale_and_determinism():
    m = occlusion_squares((112, 112), 40, 1, np.random.default_rng(3))
    assert m.sum() == 20 * 20  # 40 px at 224 -> 20 px at 112
    rows, cols = np.nonzero(m)
    assert rows.max() - rows.min() == 19 and cols.max() - cols.min() == 19
    np.testing.assert_array_equal(m, occlusion_squares((112, 112), 40, 1, np.random.default_rng(3)))
    assert not occlusion_squares((64, 64), 0, 1, np.random.default_rng(0)).any()


def test_direct_crop_matches_rectify_then_crop():
    """Rendering a crop straight from the fisheye equals rectifying the frame and cropping it."""
    import cv2

    from prinet.geometry.camera import crop_affine

    mei = MeiCamera.mmaud_left().scaled(0.25)
    rect = PinholeCamera.from_fov(120.0, 320, 240)
    rng = np.random.default_rng(0)
    # a smooth raw image, so both resampling paths see the same signal
    yy, xx = np.mgrid[0:240, 0:320]
    raw = np.stack([(xx * 0.8) % 256, (yy * 1.1) % 256, ((xx + yy) * 0.5) % 256], -1).astype(np.uint8)
    raw = cv2.GaussianBlur(raw, (0, 0), 3)
    r = Rectifier(mei, rect)
    full = r.full(raw)
    box = np.array([140.0, 100.0, 172.0, 132.0]) + rng.uniform(-3, 3, 4)
    direct = r.crop(raw, box, (32, 32)).astype(float)
    via_full = cv2.warpAffine(full, crop_affine(box, (32, 32)), (32, 32), flags=cv2.INTER_LINEAR).astype(
        float
    )
    assert np.abs(direct - via_full)[2:-2, 2:-2].mean() < 1.5  # two resamplings vs one: small blur difference


def test_rectifier_rejects_wrong_images():
    mei = MeiCamera.mmaud_left().scaled(0.1)
    r = Rectifier(mei, PinholeCamera.from_fov(100.0, 64, 48))
    with pytest.raises(ValueError, match=r"raw image: expected 96x128"):
        r.full(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ValueError, match=r"raw image: expected \(H, W, 3\) uint8, found float64"):
        r.full(np.zeros((96, 128, 3)))


def test_masked_full_equals_masking_the_full_rectified_view():
    mei = MeiCamera.mmaud_left().scaled(0.25)
    r = Rectifier(mei, PinholeCamera.from_fov(120.0, 320, 240))
    raw = np.random.default_rng(1).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    for box in ([100.3, 80.7, 131.2, 99.9], [-20.0, -5.0, 12.5, 30.0], [300.0, 200.0, 330.0, 260.0]):
        np.testing.assert_array_equal(r.masked_full(raw, box), mask_outside_box(r.full(raw), box))
