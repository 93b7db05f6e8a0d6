import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from prinet.geometry import se3

finite = st.floats(-10, 10, allow_nan=False)
vec3 = st.tuples(finite, finite, finite)


@given(vec3, vec3, vec3, vec3)
def test_compose_invert_round_trip(rv1, t1, rv2, t2):
    a_from_b = se3.pose_from_rotvec(np.array(rv1) / 5, t1)
    b_from_c = se3.pose_from_rotvec(np.array(rv2) / 5, t2)
    a_from_c = se3.compose(a_from_b, b_from_c)
    np.testing.assert_allclose(se3.compose(a_from_b, se3.invert(a_from_b)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(se3.invert(se3.invert(a_from_c)), a_from_c, atol=1e-12)
    pts_c = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 9.0]])
    chained = se3.transform_points(a_from_b, se3.transform_points(b_from_c, pts_c))
    np.testing.assert_allclose(se3.transform_points(a_from_c, pts_c), chained, atol=1e-9)


def test_rotation_constructors_agree():
    rot = Rotation.from_euler("zyx", [0.3, -0.2, 1.1])
    t = [1.0, -2.0, 0.5]
    by_matrix = se3.pose_from_matrix(rot.as_matrix(), t)
    np.testing.assert_allclose(se3.pose_from_rotvec(rot.as_rotvec(), t), by_matrix, atol=1e-12)
    np.testing.assert_allclose(se3.pose_from_quat(rot.as_quat(), t), by_matrix, atol=1e-12)
    # intrinsic XYZ with reversed angles = extrinsic zyx
    np.testing.assert_allclose(se3.pose_from_euler("XYZ", [1.1, -0.2, 0.3], t), by_matrix, atol=1e-12)


def test_transform_points_known_values():
    # 90 deg about z, then shift: x -> y
    a_from_b = se3.pose_from_rotvec([0, 0, np.pi / 2], [1, 0, 0])
    np.testing.assert_allclose(se3.transform_points(a_from_b, [[1.0, 0, 0]]), [[1.0, 1.0, 0]], atol=1e-12)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: se3.pose_from_matrix(np.eye(3) * 2), "not a rotation"),
        (lambda: se3.pose_from_matrix(np.eye(4)), r"rotation: expected shape \(3, 3\)"),
        (lambda: se3.pose_from_quat([0, 0, 0, 2.0]), "unit quaternion"),
        (lambda: se3.pose_from_rotvec([0, 0, np.nan]), "rotvec: values must be finite"),
        (lambda: se3.transform_points(np.eye(4), np.zeros((3, 2))), r"pts_b: expected shape \(N, 3\)"),
        (lambda: se3.invert(np.diag([1.0, 1.0, -1.0, 1.0])), "not a rotation"),
        (lambda: se3.compose(np.eye(3), np.eye(4)), r"a_from_b: expected a \(4, 4\) pose"),
    ],
)
def test_bad_input_names_the_argument(call, match):
    with pytest.raises(ValueError, match=match):
        call()
