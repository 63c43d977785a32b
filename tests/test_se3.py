import numpy as np
import pytest

from palletrack.kinematics import se3


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def test_invert_round_trip(rng):
    for _ in range(50):
        T = se3.random_transform(rng, max_translation=5.0)
        np.testing.assert_allclose(T @ se3.invert(T), np.eye(4), atol=1e-12)
        np.testing.assert_allclose(se3.invert(se3.invert(T)), T, atol=1e-12)


def test_compose_matches_pointwise_chain(rng):
    T_a_b, T_b_c, T_c_d = (se3.random_transform(rng) for _ in range(3))
    pts_d = rng.normal(size=(20, 3))
    chained = se3.transform_points(T_a_b, se3.transform_points(T_b_c, se3.transform_points(T_c_d, pts_d)))
    np.testing.assert_allclose(se3.transform_points(se3.compose(T_a_b, T_b_c, T_c_d), pts_d), chained, atol=1e-12)
    # inverse of a product is the reversed product of inverses
    np.testing.assert_allclose(
        se3.invert(T_a_b @ T_b_c), se3.invert(T_b_c) @ se3.invert(T_a_b), atol=1e-12
    )


def test_pitch_roll_extraction_is_exact_for_yx_composition(rng):
    for _ in range(50):
        a, b = rng.uniform(-0.5, 0.5, size=2)
        R = se3.rot_y(a) @ se3.rot_x(b)
        assert se3.pitch(R) == pytest.approx(a, abs=1e-12)
        assert se3.roll(R) == pytest.approx(b, abs=1e-12)
        # yaw about the vertical does not change the paper's pitch extraction
        # (it is defined in the rotated frame's x-z plane), but a pure yaw gives pitch 0
        assert se3.pitch(se3.rot_z(a)) == pytest.approx(0.0, abs=1e-12)
        assert se3.yaw(se3.rot_z(a)) == pytest.approx(a, abs=1e-12)


def test_positive_pitch_lowers_the_tip():
    tip = se3.transform_points(se3.rot_y(np.radians(3.0)), np.array([[1.0, 0.0, 0.0]]))[0]
    assert tip[2] < 0  # +x tips down for positive rotation about +y (y points left)
    assert tip[2] == pytest.approx(-np.sin(np.radians(3.0)))


def test_positive_roll_lifts_the_left_side():
    left = se3.transform_points(se3.rot_x(0.1), np.array([[0.0, 1.0, 0.0]]))[0]
    assert left[2] > 0
    assert se3.roll(se3.rot_x(0.1)) == pytest.approx(0.1)


def test_so3_exp_is_rodrigues_and_skew_is_the_cross_product(rng):
    for _ in range(20):
        w, v = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(se3.skew(w) @ v, np.cross(w, v), atol=1e-12)
        angle = rng.uniform(0.0, 3.0)
        w *= angle / np.linalg.norm(w)
        R = se3.so3_exp(w)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert se3.rotation_angle(R) == pytest.approx(angle, abs=1e-9)
        np.testing.assert_allclose(R @ w, w, atol=1e-12)  # the axis stays put
    # about a coordinate axis it is the elementary rotation
    np.testing.assert_allclose(se3.so3_exp(np.array([0.0, 0.3, 0.0])), se3.rot_y(0.3)[:3, :3], atol=1e-15)
    np.testing.assert_allclose(se3.so3_exp(np.zeros(3)), np.eye(3))


def test_euler_zyx_round_trip(rng):
    for _ in range(50):
        yaw, pitch, roll = rng.uniform(-1.2, 1.2, size=3)
        R = se3.rot_z(yaw) @ se3.rot_y(pitch) @ se3.rot_x(roll)
        np.testing.assert_allclose(se3.euler_zyx(R), (yaw, pitch, roll), atol=1e-12)
        R0 = se3.rot_y(pitch) @ se3.rot_x(roll)  # without yaw: the paper's pitch and roll
        assert se3.euler_zyx(R0)[1:] == pytest.approx((se3.pitch(R0), se3.roll(R0)), abs=1e-12)


def test_adjoint_moves_a_twist_between_frames(rng):
    """T_a_b exp(xi_b) T_b_a == exp(Ad xi_b), to first order for a small twist."""
    T_a_b = se3.random_transform(rng, max_angle=1.0, max_translation=1.0)
    xi_b = rng.normal(size=6) * 1e-6

    def hat(xi):  # written out here, independently of se3.skew
        wx, wy, wz = xi[:3]
        return np.array([[0, -wz, wy, xi[3]], [wz, 0, -wx, xi[4]], [-wy, wx, 0, xi[5]], [0, 0, 0, 0]])

    lhs = T_a_b @ (np.eye(4) + hat(xi_b)) @ se3.invert(T_a_b)
    np.testing.assert_allclose(lhs, np.eye(4) + hat(se3.adjoint(T_a_b) @ xi_b), atol=1e-11)


def test_rotation_angle(rng):
    assert se3.rotation_angle(se3.rot_z(0.3) @ se3.translation(1, 2, 3)) == pytest.approx(0.3)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.eye(3), "4x4"),
        (np.diag([1.0, 1.0, 2.0, 1.0]), "orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "orthonormal"),
        (np.full((4, 4), np.nan), "non-finite"),
        (np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]), "last row"),
    ],
)
def test_check_transform_rejects(bad, match):
    with pytest.raises(ValueError, match=match):
        se3.check_transform(bad, "T_x_y")
