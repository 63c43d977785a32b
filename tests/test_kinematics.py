import math

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.kinematics import ForkState, OrientedBox, make_camera, make_kinematics, se3

# Geometry pinned here so that the hand-computed poses below do not depend on defaults.
GEOMETRY = {
    "truck.reach_base_x_m": 0.3,
    "truck.heel_x_m": 0.2,
    "truck.tilt_axis_from_heel_m": [-0.05, -0.12],
    "truck.mast.breakpoint_m": 0.2,
    "truck.mast.slopes": [0.0, 0.5],
    "truck.camera_mount.xyz_m": [0.05, 0.0, 2.2],
    "truck.camera_mount.pitch_down_deg": 60.0,
    "pallet.heel_gap_m": 0.01,
}


@pytest.fixture(scope="module")
def kin():
    return make_kinematics(load_config(overrides=GEOMETRY))


def state(h=1.0, tilt=0.0, reach=0.1):
    return ForkState(reach=reach, fork_height=h, tilt=tilt, limit_switch=True)


def test_mast_mapping_continuous_and_monotonic(kin):
    f = kin.geometry.mast
    bp = f.breakpoint
    eps = 1e-9
    assert f(bp - eps) == pytest.approx(f(bp + eps), abs=1e-8)
    h = np.linspace(0.0, 2.5, 2001)
    assert np.all(np.diff(f(h)) >= 0)
    assert f(0.0) == 0.0


def test_camera_descends_about_half_the_fork_descent(kin):
    # over the range above free lift, the camera (on the inner mast) moves by half the fork's travel
    for h0, h1 in [(2.0, 1.7), (1.2, 0.9), (0.6, 0.3)]:
        dz_cam = kin.T_o_rgbd(state(h0))[2, 3] - kin.T_o_rgbd(state(h1))[2, 3]
        assert dz_cam == pytest.approx(0.5 * (h0 - h1), rel=1e-9)
    # during free lift the inner mast does not move
    assert kin.T_o_rgbd(state(0.15))[2, 3] == pytest.approx(kin.T_o_rgbd(state(0.05))[2, 3])


def test_known_poses_at_tilt_zero(kin):
    s = state(h=1.0, reach=0.1)
    np.testing.assert_allclose(kin.T_o_fork(s)[:3, 3], [0.6, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(kin.T_o_fork(s)[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(kin.T_o_rgbd(s)[:3, 3], [0.45, 0.0, 2.2 + 0.5 * 0.8], atol=1e-12)
    np.testing.assert_allclose(kin.T_o_pallet(s)[:3, 3], [0.6 + 0.01 + 0.55, 0.0, 1.022], atol=1e-12)
    # camera optical axis looks forward and 60 deg down; image x points right (-y of o)
    R = kin.T_o_rgbd(s)[:3, :3]
    np.testing.assert_allclose(R[:, 2], [math.cos(math.radians(60)), 0, -math.sin(math.radians(60))], atol=1e-12)
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-12)


def test_tilt_rotates_about_the_hinge(kin):
    th = math.radians(4.0)
    s = state(h=1.0, reach=0.1, tilt=th)
    hinge = np.array([0.6 - 0.05, 0.0, 1.0 - 0.12])
    heel = hinge + np.array([0.05 * math.cos(th) + 0.12 * math.sin(th), 0.0, -0.05 * math.sin(th) + 0.12 * math.cos(th)])
    np.testing.assert_allclose(kin.T_o_fork(s)[:3, 3], heel, atol=1e-12)
    assert se3.pitch(kin.T_o_fork(s)) == pytest.approx(th)
    # positive tilt lowers the tips
    tip_z = (kin.T_o_fork(s) @ [1.07, 0, 0, 1])[2]
    assert tip_z < kin.T_o_fork(s)[2, 3]


def test_chains_agree(kin):
    rng = np.random.default_rng(7)
    for _ in range(20):
        s = state(h=rng.uniform(0, 2.5), tilt=rng.uniform(-0.1, 0.1), reach=rng.uniform(0, 0.6))
        T_o_C = kin.T_o_rch(s.reach) @ kin.T_rch_inr(s.fork_height) @ kin.T_inr_rgbd
        np.testing.assert_allclose(kin.T_o_rgbd(s), T_o_C, atol=1e-12)
        T_o_pallet = kin.T_o_rch(s.reach) @ kin.T_rch_hgt(s.fork_height) @ kin.T_hgt_tilt(s.tilt) @ kin.T_tilt_pallet
        np.testing.assert_allclose(kin.T_o_pallet(s), T_o_pallet, atol=1e-12)
        np.testing.assert_allclose(kin.T_o_rgbd(s) @ kin.T_C_fork(s), kin.T_o_fork(s), atol=1e-12)
        # reach moves everything by the same x
        s2 = ForkState(reach=s.reach + 0.1, fork_height=s.fork_height, tilt=s.tilt, limit_switch=True)
        d = kin.T_o_pallet(s2)[:3, 3] - kin.T_o_pallet(s)[:3, 3]
        np.testing.assert_allclose(d, [0.1, 0, 0], atol=1e-12)


def _grid_points(box_fork_half, centre, margin_out):
    """Points just inside and just outside each face of a box."""
    pts_in, pts_out = [], []
    for axis in range(3):
        for sign in (-1, 1):
            p = np.array(centre, dtype=float)
            p[axis] += sign * (box_fork_half[axis] - margin_out)
            pts_in.append(p.copy())
            p[axis] += sign * 2 * margin_out
            pts_out.append(p.copy())
    return np.array(pts_in), np.array(pts_out)


@pytest.mark.parametrize("tilt_deg", [0.0, 3.0, -5.0])
def test_box_selects_exactly_the_points_inside(kin, tilt_deg):
    s = state(h=1.2, tilt=math.radians(tilt_deg))
    box_fork = kin.pallet_box_fork(above_top=0.8, below_top=0.03, margin=0.05)
    # in the fork frame: footprint of the pallet plus margin, from 3 cm under the top to 80 cm over it
    lo = box_fork.T_frame_box[:3, 3] - box_fork.half_extents
    hi = box_fork.T_frame_box[:3, 3] + box_fork.half_extents
    np.testing.assert_allclose(lo, [0.01 - 0.05, -0.55 - 0.05, 0.022 - 0.03], atol=1e-12)
    np.testing.assert_allclose(hi, [0.01 + 1.1 + 0.05, 0.55 + 0.05, 0.022 + 0.8], atol=1e-12)

    box_C = kin.pallet_box_C(s, above_top=0.8, below_top=0.03, margin=0.05)
    rng = np.random.default_rng(3)
    pts_fork = rng.uniform(lo - 0.3, hi + 0.3, size=(20000, 3))
    expected = np.all((pts_fork >= lo) & (pts_fork <= hi), axis=1)
    pts_C = se3.transform_points(kin.T_C_fork(s), pts_fork)
    np.testing.assert_array_equal(box_C.contains(pts_C), expected)
    # faces: 1 mm inside is in, 1 mm outside is out, after the tilt as well
    inside, outside = _grid_points(box_fork.half_extents, box_fork.T_frame_box[:3, 3], 1e-3)
    assert box_C.contains(se3.transform_points(kin.T_C_fork(s), inside)).all()
    assert not box_C.contains(se3.transform_points(kin.T_C_fork(s), outside)).any()


def test_box_rejects_nan_and_bad_extents():
    box = OrientedBox(np.eye(4), [1, 1, 1], "C")
    pts = np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [0.5, np.inf, 0]])
    np.testing.assert_array_equal(box.contains(pts), [True, False, False])
    with pytest.raises(ValueError, match="half extents"):
        OrientedBox(np.eye(4), [1, 0, 1], "C")
    with pytest.raises(ValueError, match="T_C_box"):
        OrientedBox(np.eye(3), [1, 1, 1], "C")


def test_carried_pallet_is_in_view_and_projects_into_the_image():
    cfg = load_config()
    kin, cam = make_kinematics(cfg), make_camera(cfg)
    for h in (0.3, 0.8, 1.2, 1.6):
        centre_C = se3.transform_points(kin.T_C_pallet(state(h)), np.zeros((1, 3)))
        u, v, z = cam.project(centre_C)
        assert 0 <= u[0] < cam.width and 0 <= v[0] < cam.height
        assert cam.min_depth <= z[0] <= cam.max_depth


def test_camera_intrinsics_round_trip():
    cam = make_camera(load_config())
    assert cam.fx == pytest.approx(320 / math.tan(math.radians(37.5)))
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 3.0, size=(cam.height, cam.width))
    pts = cam.unproject(depth)
    u, v, z = cam.project(pts.reshape(-1, 3))
    np.testing.assert_allclose(z, depth.ravel())
    np.testing.assert_allclose(u.reshape(cam.height, cam.width), np.broadcast_to(np.arange(cam.width), (cam.height, cam.width)), atol=1e-9)
    np.testing.assert_allclose(v.reshape(cam.height, cam.width)[:, 0], np.arange(cam.height), atol=1e-9)
    depth[0, 0] = 0.0
    assert np.isnan(cam.unproject(depth)[0, 0]).all()


def test_box_expressed_without_the_check_is_the_same_box():
    rng = np.random.default_rng(5)
    box = OrientedBox(se3.random_transform(rng, 1.0, 1.0), [0.3, 0.2, 0.1], "fork")
    T = se3.random_transform(rng, 1.0, 1.0)
    a, b = box.expressed_in(T, "C"), box.expressed_in(T, "C", check=False)
    np.testing.assert_array_equal(a.T_frame_box, b.T_frame_box)
    pts = rng.normal(size=(500, 3)) * 0.3 + T[:3, 3]
    np.testing.assert_array_equal(a.contains(pts), b.contains(pts))
    with pytest.raises(ValueError, match="T_C_box"):
        box.expressed_in(np.diag([1.0, 1.0, 2.0, 1.0]), "C")
