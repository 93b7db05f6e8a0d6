import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from prinet.geometry.lidar import (
    SPEED_OF_LIGHT,
    LivoxAvia,
    LivoxMid360,
    SpinningLidar,
    cartesian_to_spherical,
    range_from_tof,
    spherical_to_cartesian,
    tof_from_range,
)


@given(st.floats(0.01, 500), st.floats(-np.pi + 1e-6, np.pi), st.floats(-np.pi / 2 + 1e-6, np.pi / 2 - 1e-6))
def test_spherical_round_trip(r, az, el):
    p = spherical_to_cartesian(r, az, el)
    r2, az2, el2 = cartesian_to_spherical(p)
    assert r2 == pytest.approx(r, rel=1e-12)
    assert az2 == pytest.approx(az, abs=1e-9) and el2 == pytest.approx(el, abs=1e-9)


def test_equation_4_known_values():
    # eq. (4): x = r cos(phi) cos(theta), y = r cos(phi) sin(theta), z = r sin(phi)
    np.testing.assert_allclose(spherical_to_cartesian(2.0, np.pi / 2, 0.0), [0, 2, 0], atol=1e-15)
    np.testing.assert_allclose(spherical_to_cartesian(2.0, 0.0, np.pi / 6), [np.sqrt(3), 0, 1], atol=1e-15)
    np.testing.assert_allclose(spherical_to_cartesian([1.0, 3.0], 0.0, 0.0), [[1, 0, 0], [3, 0, 0]])


def test_time_of_flight():
    # eq. (5): r = c dt / 2; a 100 m target echoes after 667 ns
    assert range_from_tof(2 * 100.0 / SPEED_OF_LIGHT) == pytest.approx(100.0, rel=1e-15)
    assert tof_from_range(100.0) == pytest.approx(667.128e-9, rel=1e-5)
    np.testing.assert_allclose(range_from_tof(tof_from_range([1.0, 50.0])), [1.0, 50.0])


def angles_deg(dirs):
    _, az, el = cartesian_to_spherical(dirs)
    return np.degrees(az), np.degrees(el)


def test_avia_field_of_view_count_and_unit_norm():
    avia = LivoxAvia(seed=3)
    d = avia.directions(0)
    assert d.shape == (24000, 3) and avia.points_per_frame * avia.rate_hz == 240_000
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    az, el = angles_deg(d)
    assert np.abs(az).max() <= 35.2 + 1e-9 and np.abs(az).max() > 34.5  # 70.4 deg wide
    assert np.abs(el).max() <= 38.6 + 1e-9 and np.abs(el).max() > 37.8  # 77.2 deg tall
    assert (d[:, 0] > 0).all()  # boresight +x


def coverage(pattern, frames, bins=0.25):
    d = np.concatenate([pattern.directions(i) for i in range(frames)])
    az, el = angles_deg(d)
    h, _, _ = np.histogram2d(
        az, el, bins=[int(70.4 / bins), int(77.2 / bins)], range=[[-35.2, 35.2], [-38.6, 38.6]]
    )
    gx, gy = np.meshgrid(np.linspace(-1, 1, h.shape[0]), np.linspace(-1, 1, h.shape[1]), indexing="ij")
    return (h[gx**2 + gy**2 < 0.9] > 0).mean()


def test_avia_is_non_repetitive_and_coverage_grows():
    avia = LivoxAvia()
    assert not np.allclose(avia.directions(0), avia.directions(1))
    c = [coverage(avia, n) for n in (1, 2, 5, 10)]
    assert c[0] < c[1] < c[2] < c[3] and c[0] < 0.6 and c[3] > 0.9


def test_patterns_are_deterministic_and_seeded():
    for cls in (LivoxAvia, LivoxMid360):
        np.testing.assert_array_equal(cls(seed=0).directions(4), cls(seed=0).directions(4))
        assert not np.allclose(cls(seed=0).directions(4), cls(seed=1).directions(4))


def test_mid360_field_and_count():
    mid = LivoxMid360()
    d = mid.directions(2)
    assert d.shape == (20000, 3)
    az, el = angles_deg(d)
    assert el.min() >= -7 - 1e-9 and el.max() <= 52 + 1e-9 and el.min() < -6.5 and el.max() > 51.5
    counts, _ = np.histogram(az, bins=36, range=(-180, 180))
    assert counts.min() > 0.5 * counts.mean()  # all of 360 deg, roughly evenly


def test_spinning_rings():
    lidar = SpinningLidar(n_beams=16, n_azimuth=360, elev_min_deg=-15, elev_max_deg=15)
    d = lidar.directions(0)
    assert d.shape == (16 * 360, 3) and lidar.points_per_frame == 5760
    _, el = angles_deg(d)
    np.testing.assert_allclose(np.unique(np.round(el, 9)), np.linspace(-15, 15, 16), atol=1e-9)
    np.testing.assert_array_equal(d, lidar.directions(7))  # repeats every turn


def test_bad_input():
    with pytest.raises(ValueError, match="frame_index: expected a non-negative integer, found -1"):
        LivoxAvia().directions(-1)
    with pytest.raises(ValueError, match=r"pts: expected shape \(\.\.\., 3\)"):
        cartesian_to_spherical(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="n_beams"):
        SpinningLidar(n_beams=0)
