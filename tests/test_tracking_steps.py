"""The tracker's individual steps, each against a known answer."""

import math

import numpy as np
import pytest
import small_gicp

from palletrack.kinematics import ForkState, OrientedBox, make_camera, se3
from palletrack.synthetic import NO_NOISE, DepthNoise, SyntheticDepthCamera, ground_plane, pallet_model
from palletrack.tracking import (
    DOF_NAMES,
    DenoiseParams,
    RegistrationParams,
    build_reference,
    crop,
    downsample,
    extract,
    finite_points,
    predict,
    predict_pallet,
    register,
    sample_crop,
)
from palletrack.tracking.sampling import _denoise_pixels
from palletrack.tracking.steps import geometric_information


@pytest.fixture(scope="module")
def camera(cfg):
    return make_camera(cfg)


@pytest.fixture(scope="module")
def scene(cfg, kin):
    """A noisy organized frame of the carried carton pallet, its state and crop box."""
    p = cfg.pallet
    state = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)
    cam = SyntheticDepthCamera(make_camera(cfg), DepthNoise(sigma_m=0.002), seed=0)
    model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="carton")
    frame = cam.render(kin.T_o_rgbd(state), model, kin.T_o_pallet(state), [ground_plane()])
    t = cfg.tracker
    box = kin.pallet_box_C(state, t.crop_above_top_m, t.crop_below_top_m, t.crop_margin_m)
    return frame, state, box


# ----------------------------------------------------------------------------- crop / sample
def test_finite_points_drops_nan_inf_and_zero_depth():
    pts = np.array([[0, 0, 1.0], [np.nan, 0, 1], [0, np.inf, 1], [0, 0, 0.0], [1, 1, -1.0], [0.5, 0.5, 2.0]], dtype=np.float32)
    out = finite_points(pts)
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, [[0, 0, 1.0], [0.5, 0.5, 2.0]])


def test_crop_organized_equals_crop_of_the_flat_cloud(scene, camera):
    frame, _, box = scene
    a = crop(frame, box, camera)  # pixel window first
    b = crop(frame.reshape(-1, 3), box)  # every point
    assert a.shape[0] > 10000
    np.testing.assert_array_equal(np.sort(a, axis=0), np.sort(b, axis=0))
    assert box.contains(a).all() and np.isfinite(a).all()
    # reference implementation: OrientedBox.contains over the valid points
    ref = finite_points(frame)
    assert a.shape[0] == int(box.contains(ref).sum())


def test_crop_of_a_box_behind_or_beside_the_camera_is_empty(scene, camera):
    frame, _, box = scene
    away = box.expressed_in(se3.translation(0.0, 0.0, -10.0), "C")  # 10 m behind the camera
    assert crop(frame, away, camera).shape == (0, 3)
    beside = box.expressed_in(se3.translation(50.0, 0.0, 0.0), "C")  # projects off the image
    assert crop(frame, beside, camera).shape == (0, 3)
    assert sample_crop(frame, beside, camera, 100, np.random.default_rng(0)).shape == (0, 3)


def test_downsample_is_a_seeded_subset_without_repeats():
    pts = np.arange(3000.0).reshape(1000, 3)
    a = downsample(pts, 100, np.random.default_rng(4))
    b = downsample(pts, 100, np.random.default_rng(4))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (100, 3) and len({tuple(r) for r in a}) == 100
    assert {tuple(r) for r in a} <= {tuple(r) for r in pts}
    few = downsample(pts[:50], 100, np.random.default_rng(4))
    assert few.shape == (50, 3) and {tuple(r) for r in few} == {tuple(r) for r in pts[:50]}


def test_sample_crop_draws_distinct_points_of_the_box(scene, camera):
    frame, _, box = scene
    full = crop(frame, box, camera)
    got = sample_crop(frame, box, camera, 5000, np.random.default_rng(1), denoise=None)
    assert got.shape == (5000, 3)
    assert box.contains(got).all()
    assert len({tuple(r) for r in got}) == 5000  # no pixel twice
    assert {tuple(r) for r in got} <= {tuple(r) for r in full}
    # uniform: the sample's depth distribution matches the crop's (means within 1.5 cm)
    assert abs(got[:, 2].mean() - full[:, 2].mean()) < 0.015
    # an unorganized cloud gives a subset of the same crop too
    flat = sample_crop(frame.reshape(-1, 3), box, None, 5000, np.random.default_rng(1))
    assert flat.shape == (5000, 3) and {tuple(r) for r in flat} <= {tuple(r) for r in full}


def test_sample_crop_falls_back_to_the_whole_window_when_the_box_is_sparse(scene, camera):
    frame, _, box = scene
    full = crop(frame, box, camera)
    # ask for more than the box holds: all of it comes back
    got = sample_crop(frame, box, camera, full.shape[0] + 1000, np.random.default_rng(2), oversample=1.0)
    assert got.shape == full.shape


def test_denoise_smooths_planes_and_drops_flying_pixels(cfg, kin, camera):
    """A plane seen with 5 mm noise: 3x3 smoothing cuts the noise about threefold; a mixed
    pixel floating between two depths is dropped."""
    state = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)
    T_o_C = kin.T_o_rgbd(state)
    noisy_cam = SyntheticDepthCamera(camera, DepthNoise(sigma_m=0.005, invalid_fraction=0.0, flying_fraction=0.0), seed=3)
    model = pallet_model(1.1, 1.1, 0.144, 0.022, load="none")
    far = kin.T_o_pallet(state) @ se3.translation(0.0, 0.0, -50.0)  # pallet out of the way: ground only
    frame = noisy_cam.render(T_o_C, model, far, [ground_plane()])
    # a box around a patch of ground 2 m ahead
    box = OrientedBox(se3.invert(T_o_C) @ se3.translation(2.0, 0.0, 0.0), np.array([0.3, 0.3, 0.05]), "C")
    rng = np.random.default_rng(0)
    raw = sample_crop(frame, box, camera, 2000, rng, denoise=None)
    smooth = sample_crop(frame, box, camera, 2000, rng, denoise=DenoiseParams(jump=0.02, min_support=5))
    z_raw = se3.transform_points(T_o_C, raw)[:, 2]
    z_smooth = se3.transform_points(T_o_C, smooth)[:, 2]
    assert np.std(z_smooth) < np.std(z_raw) / 2.5
    assert abs(np.mean(z_smooth)) < 1e-3
    # a mixed pixel floating 20% in front of the ground is dropped, its neighbours are kept
    p_C = se3.transform_points(se3.invert(T_o_C), np.array([[2.0, 0.0, 0.0]]))
    u, v, _ = camera.project(p_C)
    u_px, v_px = int(round(float(u[0]))), int(round(float(v[0])))
    frame2 = frame.copy()
    frame2[v_px, u_px] *= 0.8
    ids = np.array([v_px * camera.width + u_px, (v_px + 5) * camera.width + u_px])
    _, keep = _denoise_pixels(frame2, ids, DenoiseParams(jump=0.02, min_support=5))
    assert keep.tolist() == [False, True]


# ----------------------------------------------------------------------------- predict / extract
def test_prediction_carries_points_with_the_fork(kin):
    """Points fixed to the fork, seen at start, are where the prediction puts them after a
    descent with the camera on the inner mast and a tilt change."""
    rng = np.random.default_rng(0)
    points_fork = rng.uniform([0.0, -0.5, 0.0], [1.1, 0.5, 0.8], size=(50, 3))
    s0 = ForkState(reach=0.2, fork_height=1.5, tilt=0.0, limit_switch=True)
    for h, tilt in [(1.2, 0.0), (1.0, math.radians(4.0)), (0.5, math.radians(-5.0)), (0.15, 0.0)]:
        st = ForkState(reach=0.2, fork_height=h, tilt=tilt, limit_switch=True)
        T_Ct_C0 = predict(kin.T_C_fork(s0), kin.T_C_fork(st))
        p_C0 = se3.transform_points(kin.T_C_fork(s0), points_fork)
        np.testing.assert_allclose(se3.transform_points(T_Ct_C0, p_C0), se3.transform_points(kin.T_C_fork(st), points_fork), atol=1e-12)
    # the camera rides the inner mast: over 0.3 m of descent above free lift, points on the
    # fork come 0.15 m closer to it vertically (in o)
    st = ForkState(reach=0.2, fork_height=1.2, tilt=0.0, limit_switch=True)
    T = kin.T_o_rgbd(st) @ predict(kin.T_C_fork(s0), kin.T_C_fork(st)) @ se3.invert(kin.T_o_rgbd(s0))
    assert T[2, 3] == pytest.approx(-0.3, abs=1e-12)  # in o the fork's points go down 0.3 m ...
    dz_cam = kin.T_o_rgbd(st)[2, 3] - kin.T_o_rgbd(s0)[2, 3]
    assert dz_cam == pytest.approx(-0.15, abs=1e-12)  # ... the camera 0.15 m


def test_predicted_pallet_is_the_fork_carried_pose_or_the_prior(kin):
    """Without a prior the prediction is where the fork carries the pallet (what the
    kinematics say directly); with a prior it is the prior seen from the current camera."""
    s0 = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)
    st = ForkState(reach=0.1, fork_height=0.8, tilt=math.radians(2.0), limit_switch=True)
    T_C0_fork = kin.T_C_fork(s0)
    T_C0_P = T_C0_fork @ kin.T_fork_pallet
    carried = predict_pallet(T_C0_fork, T_C0_P, kin.T_C_fork(st), kin.T_o_rgbd(st))
    np.testing.assert_allclose(carried, kin.T_C_pallet(st), atol=1e-12)
    prior = se3.translation(0.3, 0.0, 0.0) @ kin.T_o_pallet(s0)
    resting = predict_pallet(T_C0_fork, T_C0_P, kin.T_C_fork(st), kin.T_o_rgbd(st), prior_T_o_pallet=prior)
    np.testing.assert_allclose(kin.T_o_rgbd(st) @ resting, prior, atol=1e-12)


def test_extract_recovers_a_known_relative_pose(kin):
    s0 = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)
    st = ForkState(reach=0.1, fork_height=0.9, tilt=math.radians(-3.0), limit_switch=True)
    T_fork_pallet = kin.T_fork_pallet
    # the pallet: pitched 2.5 deg and rolled 0.7 deg relative to the fork, 40 mm up in o
    T_o_pallet_true = se3.translation(0, 0, 0.04) @ kin.T_o_fork(st) @ T_fork_pallet @ se3.rot_y(math.radians(2.5)) @ se3.rot_x(math.radians(0.7))
    T_C_pallet_true = se3.invert(kin.T_o_rgbd(st)) @ T_o_pallet_true
    T_C_correction = T_C_pallet_true @ se3.invert(kin.T_C_pallet(st))
    m = extract(T_C_correction, kin.T_o_rgbd(st), kin.T_C_fork(st), T_fork_pallet, se3.pitch(kin.T_o_pallet(s0)))
    assert math.degrees(m.relative_tilt) == pytest.approx(2.5, abs=1e-9)
    assert math.degrees(m.relative_roll) == pytest.approx(0.7, abs=1e-9)
    assert m.height_offset == pytest.approx(0.04, abs=1e-12)
    assert math.degrees(m.pallet_tilt_change) == pytest.approx(-3.0 + 2.5, abs=1e-9)
    np.testing.assert_allclose(m.T_o_pallet, T_o_pallet_true, atol=1e-12)
    # the controller's rule: tilt reference = measured tilt + relative tilt puts the fork
    # parallel to the pallet
    assert math.degrees(st.tilt + m.relative_tilt) == pytest.approx(se3.pitch(T_o_pallet_true) * 180 / math.pi, abs=1e-9)
    # identity correction: carried, nothing to report
    m0 = extract(np.eye(4), kin.T_o_rgbd(st), kin.T_C_fork(st), T_fork_pallet, se3.pitch(kin.T_o_pallet(s0)))
    assert m0.relative_tilt == pytest.approx(0.0, abs=1e-12) and m0.height_offset == pytest.approx(0.0, abs=1e-12)


# ----------------------------------------------------------------------------- register
def _box_scene(rng, n=6000):
    """Points on a deck, a carton's front face, lid and one side face, in pallet
    coordinates: every DoF is observed (the side face pins y)."""
    top = np.c_[rng.uniform(-0.55, 0.55, n), rng.uniform(-0.55, 0.55, n), np.zeros(n)]
    front = np.c_[np.full(n // 3, -0.3), rng.uniform(-0.4, 0.4, n // 3), rng.uniform(0.0, 0.45, n // 3)]
    lid = np.c_[rng.uniform(-0.3, 0.45, n // 2), rng.uniform(-0.4, 0.4, n // 2), np.full(n // 2, 0.45)]
    side = np.c_[rng.uniform(-0.3, 0.45, n // 3), np.full(n // 3, 0.4), rng.uniform(0.0, 0.45, n // 3)]
    return np.vstack([top, front, lid, side])


@pytest.mark.parametrize(
    "params",
    [
        RegistrationParams(),  # constrained point-to-plane, y and yaw locked
        RegistrationParams(registration_type="GICP", locked_dofs=()),
        RegistrationParams(registration_type="PLANE_ICP", locked_dofs=()),
    ],
    ids=["constrained", "small_gicp-GICP", "small_gicp-PLANE_ICP"],
)
def test_register_recovers_a_known_pallet_pose(params):
    rng = np.random.default_rng(0)
    P = _box_scene(rng)
    T_C0_P = se3.from_rt(se3.rot_x(math.radians(-150))[:3, :3], [0.0, 0.3, 1.6])
    ref = build_reference(se3.transform_points(T_C0_P, P), T_C0_P, T_C0_P, params)
    # the pallet now: pitched 4 deg, rolled 1 deg, raised 50 mm and shifted 8 mm along x
    D = se3.translation(0.008, 0.0, 0.05) @ se3.rot_y(math.radians(4.0)) @ se3.rot_x(math.radians(1.0))
    T_C_P_true = T_C0_P @ D
    measured = se3.transform_points(T_C_P_true, _box_scene(np.random.default_rng(1)))  # other samples, same surfaces
    reg = register(ref, measured, T_C0_P, params)
    assert reg.converged and reg.reason is None
    E = se3.invert(T_C_P_true) @ reg.T_C_P
    assert math.degrees(se3.rotation_angle(E)) < 0.01
    assert np.linalg.norm(E[:3, 3]) < 0.5e-3
    assert reg.fitness > 0.99 and reg.inlier_rmse < 1e-3


def test_locked_dofs_stay_exactly_at_the_lock_reference():
    """Even when the measured pallet has slid sideways and yawed, y and yaw relative to the
    lock reference stay zero; the free DoFs are still found."""
    rng = np.random.default_rng(0)
    P = _box_scene(rng)
    T_C0_P = se3.from_rt(se3.rot_x(math.radians(-150))[:3, :3], [0.0, 0.3, 1.6])
    params = RegistrationParams()
    ref = build_reference(se3.transform_points(T_C0_P, P), T_C0_P, T_C0_P, params)
    D = se3.translation(0.01, 0.004, 0.03) @ se3.rot_z(math.radians(0.3)) @ se3.rot_y(math.radians(-5.0)) @ se3.rot_x(math.radians(0.5))
    measured = se3.transform_points(T_C0_P @ D, _box_scene(np.random.default_rng(1)))
    reg = register(ref, measured, T_C0_P, params, T_C_P_locked=T_C0_P)
    D_est = se3.invert(T_C0_P) @ reg.T_C_P
    assert D_est[1, 3] == pytest.approx(0.0, abs=1e-12)
    assert math.atan2(D_est[1, 0], D_est[0, 0]) == pytest.approx(0.0, abs=1e-12)
    assert math.degrees(se3.pitch(D_est)) == pytest.approx(-5.0, abs=0.02)
    assert D_est[2, 3] == pytest.approx(0.03, abs=1e-3)


def test_small_gicp_hessian_moved_to_the_pallet_frame_is_the_point_to_plane_information():
    """small_gicp's H is for perturbations in the measured (source) frame; moved with the
    adjoint it must match the point-to-plane information computed in the pallet frame."""
    rng = np.random.default_rng(0)
    P = _box_scene(rng)
    T_C0_P = se3.from_rt((se3.rot_x(math.radians(-140)) @ se3.rot_z(0.3))[:3, :3], [0.1, 0.4, 1.6])
    params = RegistrationParams(registration_type="PLANE_ICP", locked_dofs=())
    ref = build_reference(se3.transform_points(T_C0_P, P), T_C0_P, T_C0_P, params)
    T_C_P = se3.from_rt(se3.rot_x(math.radians(-130))[:3, :3], [0.0, 0.2, 1.4])
    measured = se3.transform_points(T_C_P, ref.points_P)  # the very same points
    reg = register(ref, measured, T_C_P @ se3.rot_y(0.01) @ se3.translation(0.005, 0.0, 0.003), params)
    np.testing.assert_allclose(reg.T_C_P, T_C_P, atol=1e-9)
    G = geometric_information(ref.points_P, ref.normals_P)
    assert np.abs(reg.information - G).max() < 0.02 * np.abs(G).max()


def test_geometric_information_of_a_plane_sees_only_z_roll_pitch():
    rng = np.random.default_rng(0)
    n = 1000
    pts = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-0.5, 0.5, n), np.zeros(n)]
    H = geometric_information(pts, np.tile([0.0, 0.0, 1.0], (n, 1)))
    i = {name: k for k, name in enumerate(DOF_NAMES)}
    assert H[i["z"], i["z"]] == pytest.approx(n)
    for name in ("x", "y", "yaw"):
        assert H[i[name], i[name]] == pytest.approx(0.0, abs=1e-12)
    assert H[i["pitch"], i["pitch"]] == pytest.approx(np.sum(pts[:, 0] ** 2))


def test_params_reject_locks_without_the_constrained_solver():
    with pytest.raises(ValueError, match="PLANE_ICP"):
        RegistrationParams(registration_type="GICP", locked_dofs=("y",))
    with pytest.raises(ValueError, match="unknown"):
        RegistrationParams(locked_dofs=("sideways",))
