"""The synthetic depth camera: geometry against hand-placed truth, and its artefacts."""

import math

import numpy as np
import pytest

from palletrack.kinematics import ForkState, make_camera, se3
from palletrack.synthetic import (
    LOADS,
    NO_NOISE,
    DepthNoise,
    SyntheticDepthCamera,
    descent_sequence,
    displaced_case,
    displaced_pallet_pose,
    ground_plane,
    ground_truth,
    make_synthetic_camera,
    pallet_model,
    support_plane,
)


@pytest.fixture(scope="module")
def state():
    return ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)


def model(cfg, load="carton"):
    p = cfg.pallet
    return pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load=load)


def test_frame_is_organized_float32_in_the_optical_frame(cfg, kin, state):
    cam = make_synthetic_camera(cfg, seed=0)
    pts = cam.render(kin.T_o_rgbd(state), model(cfg), kin.T_o_pallet(state), [ground_plane()])
    assert pts.shape == (576, 640, 3) and pts.dtype == np.float32
    valid = np.isfinite(pts).all(axis=-1)
    # invalid pixels are NaN in all three coordinates, valid ones lie in front of the camera
    assert np.all(np.isnan(pts[~valid]))
    assert np.all(pts[valid][:, 2] > 0)
    # the pixel ray of every valid point is its own pixel's (planar depth times the ray)
    rays = make_camera(cfg).pixel_rays
    np.testing.assert_allclose(pts[valid][:, :2] / pts[valid][:, 2:], rays[valid][:, :2], atol=1e-5)


def test_noise_free_gazing_point_lands_where_the_kinematics_put_it(cfg, kin, state):
    """The pallet's top-surface centre (on the middle deck board) is seen at its kinematic
    position, through the pixel the camera model projects it to."""
    cam = SyntheticDepthCamera(make_camera(cfg), NO_NOISE, seed=0)
    pts = cam.render(kin.T_o_rgbd(state), model(cfg, "none"), kin.T_o_pallet(state), [ground_plane()])
    centre_C = kin.T_C_pallet(state)[:3, 3]
    u, v, z = cam.camera.project(centre_C[None])
    pixel = pts[int(round(v[0])), int(round(u[0]))]
    # the pixel centre is up to half a pixel from the projected point: compare the depth
    # along that pixel's ray with the top plane's
    T_pallet_C = se3.invert(kin.T_C_pallet(state))
    assert se3.transform_points(T_pallet_C, pixel[None].astype(np.float64))[0, 2] == pytest.approx(0.0, abs=1e-5)
    assert np.linalg.norm(pixel - centre_C) < 0.01  # within about two pixels' footprint


def test_top_surfaces_are_planes_of_the_placed_pose(cfg, kin, state):
    """Noise-free points of the carried empty pallet, moved into the true pallet frame, lie
    on its top surface z = 0 or below it (gaps, faces); the largest group sits exactly on
    z = 0, whatever pose the pallet is given."""
    cam = SyntheticDepthCamera(make_camera(cfg), NO_NOISE, seed=0)
    T_o_pallet = displaced_pallet_pose(kin.T_o_pallet(state), math.radians(4.0), 0.05, relative_roll=math.radians(1.0))
    pts = cam.render(kin.T_o_rgbd(state), model(cfg, "none"), T_o_pallet, [support_plane(T_o_pallet, cfg.pallet.height_m)])
    pts = pts[np.isfinite(pts).all(axis=-1)].astype(np.float64)
    p_pallet = se3.transform_points(se3.invert(T_o_pallet) @ kin.T_o_rgbd(state), pts)
    on_pallet = np.all(np.abs(p_pallet[:, :2]) <= 0.55 + 1e-6, axis=1) & (p_pallet[:, 2] > -0.2)
    z = p_pallet[on_pallet, 2]
    assert np.all(z <= 1e-5)
    assert np.mean(np.abs(z) < 1e-5) > 0.6  # mostly the top deck; the rest seen through its gaps


def test_depth_noise_has_the_configured_sigma(cfg, kin, state):
    T_o_C, T_o_pallet = kin.T_o_rgbd(state), kin.T_o_pallet(state)
    m = model(cfg)
    clean = SyntheticDepthCamera(make_camera(cfg), NO_NOISE).render(T_o_C, m, T_o_pallet, [ground_plane()])
    for sigma in (0.002, 0.005):
        noisy = SyntheticDepthCamera(make_camera(cfg), DepthNoise(sigma_m=sigma, invalid_fraction=0, flying_fraction=0), seed=1).render(
            T_o_C, m, T_o_pallet, [ground_plane()]
        )
        dz = (noisy[..., 2] - clean[..., 2]).ravel()
        dz = dz[np.isfinite(dz)]
        assert np.std(dz) == pytest.approx(sigma, rel=0.03)
        assert abs(np.mean(dz)) < 0.05 * sigma


def test_one_percent_of_pixels_invalid_at_random(cfg, kin, state):
    T_o_C, T_o_pallet = kin.T_o_rgbd(state), kin.T_o_pallet(state)
    m = model(cfg)
    clean = SyntheticDepthCamera(make_camera(cfg), NO_NOISE).render(T_o_C, m, T_o_pallet, [ground_plane()])
    noisy = SyntheticDepthCamera(make_camera(cfg), DepthNoise(sigma_m=0.0, flying_fraction=0.0), seed=2).render(
        T_o_C, m, T_o_pallet, [ground_plane()]
    )
    had_return = np.isfinite(clean[..., 2])
    lost = had_return & ~np.isfinite(noisy[..., 2])
    assert lost.sum() / had_return.sum() == pytest.approx(0.01, abs=0.0015)


def test_mixed_pixels_appear_only_at_depth_edges(cfg, kin, state):
    T_o_C, T_o_pallet = kin.T_o_rgbd(state), kin.T_o_pallet(state)
    m = model(cfg)
    clean = SyntheticDepthCamera(make_camera(cfg), NO_NOISE).render(T_o_C, m, T_o_pallet, [ground_plane()])
    mixed = SyntheticDepthCamera(make_camera(cfg), DepthNoise(sigma_m=0.0, invalid_fraction=0.0), seed=3).render(
        T_o_C, m, T_o_pallet, [ground_plane()]
    )
    z0, z1 = clean[..., 2].astype(np.float64), mixed[..., 2].astype(np.float64)
    moved = np.isfinite(z0) & np.isfinite(z1) & (np.abs(z1 - z0) > 0.005)
    assert moved.sum() > 500  # there are flying pixels ...
    # ... each next to a depth step of more than the edge threshold in the clean image, or
    # next to a pixel with no return in range (the far floor behind the load's top edge)
    pad = np.pad(z0, 1, mode="edge")
    H, W = z0.shape
    nb = np.stack([pad[dv : dv + H, du : du + W] for dv in range(3) for du in range(3)])
    gap = np.isnan(nb).any(axis=0)
    with np.errstate(invalid="ignore"):
        lo = np.nanmin(np.where(np.isnan(nb), np.inf, nb), axis=0)
        hi = np.nanmax(np.where(np.isnan(nb), -np.inf, nb), axis=0)
    assert np.all(gap[moved] | (hi[moved] - lo[moved] > 0.03))
    # and their depth lies between the near and the far surface around them
    assert np.all(z1[moved] >= lo[moved] - 1e-6)
    closed = moved & ~gap
    assert closed.sum() > 300 and np.all(z1[closed] <= hi[closed] + 1e-6)


def test_same_seed_same_frame(cfg, kin, state):
    args = (kin.T_o_rgbd(state), model(cfg, "irregular"), kin.T_o_pallet(state), [ground_plane()])
    a = make_synthetic_camera(cfg, seed=5).render(*args)
    b = make_synthetic_camera(cfg, seed=5).render(*args)
    c = make_synthetic_camera(cfg, seed=6).render(*args)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(np.nan_to_num(a), np.nan_to_num(c))


@pytest.mark.parametrize("load", LOADS)
def test_loads_stay_inside_the_crop_box_and_rest_on_the_deck(cfg, kin, load):
    m = model(cfg, load)
    lo, hi = m.bounds()
    box = kin.pallet_box_fork(cfg.tracker.crop_above_top_m, cfg.tracker.crop_below_top_m, cfg.tracker.crop_margin_m)
    corners_fork = se3.transform_points(kin.T_fork_pallet, np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (0.0, hi[2])]))
    assert box.contains(corners_fork).all()
    assert lo[2] == pytest.approx(-cfg.pallet.height_m)
    if load != "none":
        load_lo = m.box_lo[[n.startswith("carton") for n in m.names]]
        assert np.min(load_lo[:, 2]) == pytest.approx(0.0)  # cartons stand on the top deck


def test_block_pallet_has_nine_blocks_where_stringers_were(cfg):
    p = cfg.pallet
    blocks = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="none", supports="blocks")
    stringers = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="none")
    assert sum(n.startswith("block_") for n in blocks.names) == 9
    assert sum(n.startswith("stringer_") for n in stringers.names) == 3
    np.testing.assert_allclose(blocks.bounds()[0], stringers.bounds()[0])
    np.testing.assert_allclose(blocks.bounds()[1], stringers.bounds()[1])
    with pytest.raises(ValueError):
        pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, supports="legs")


def test_displaced_pose_and_ground_truth(kin, state):
    T = displaced_pallet_pose(kin.T_o_pallet(state), math.radians(3.0), 0.04, relative_roll=math.radians(-1.0))
    truth = ground_truth(kin, state, state, T)
    assert math.degrees(truth.relative_tilt) == pytest.approx(3.0, abs=1e-9)
    assert math.degrees(truth.relative_roll) == pytest.approx(-1.0, abs=1e-9)
    assert truth.height_offset == pytest.approx(0.04, abs=1e-12)
    # tipping the far end down about the far top edge raises the centre by L/2 sin(pitch)
    T2 = displaced_pallet_pose(kin.T_o_pallet(state), math.radians(3.0), 0.0, pivot_x=0.55)
    assert ground_truth(kin, state, state, T2).height_offset == pytest.approx(0.55 * math.sin(math.radians(3.0)), abs=1e-9)
    # a carried pallet on a tilted fork: no relative tilt, the pitch change is the tilt
    tilted = ForkState(reach=0.1, fork_height=0.9, tilt=math.radians(2.0), limit_switch=True)
    t3 = ground_truth(kin, tilted, state, kin.T_o_pallet(tilted))
    assert t3.relative_tilt == pytest.approx(0.0, abs=1e-12) and t3.height_offset == pytest.approx(0.0, abs=1e-12)
    assert math.degrees(t3.pallet_tilt_change) == pytest.approx(2.0, abs=1e-9)


def test_displaced_case_renders_both_frames_with_truth(cfg, kin):
    cam = make_synthetic_camera(cfg, seed=0)
    f0, f1 = displaced_case(kin, cam, model(cfg), cfg.pallet.height_m, descent=0.2, tilt_change=math.radians(-3), relative_pitch=math.radians(2), height_offset=0.03)
    assert f0.truth.relative_tilt == 0.0 and f0.truth.height_offset == 0.0
    assert math.degrees(f1.truth.relative_tilt) == pytest.approx(2.0, abs=1e-9)
    assert f1.truth.height_offset == pytest.approx(0.03, abs=1e-12)
    assert f1.state.fork_height == pytest.approx(1.0)
    assert np.isfinite(f1.points_C).all(axis=-1).mean() > 0.5


def test_descent_sequence_lands_and_leaves_the_fork(cfg, kin):
    cam = SyntheticDepthCamera(make_camera(cfg), NO_NOISE, seed=0)
    frames = list(descent_sequence(kin, cam, model(cfg, "none"), cfg.pallet.height_m, descent=0.2, speed=0.2, rate_hz=10.0, surface_pitch=math.radians(-3.0)))
    assert len(frames) == 11
    carried = [f for f in frames if f.state.fork_height > 1.2 - 0.4 * 0.2 + 1e-9]
    assert all(abs(f.truth.relative_tilt) < 1e-12 and abs(f.truth.height_offset) < 1e-12 for f in carried)
    last = frames[-1]
    # settled on the -3 deg surface with the fork tilted half way (tilt_follow 0.5)
    assert math.degrees(se3.pitch(last.T_o_pallet)) == pytest.approx(-3.0, abs=1e-9)
    assert math.degrees(last.truth.relative_tilt) == pytest.approx(-1.5, abs=1e-9)
    offsets = [f.truth.height_offset for f in frames]
    assert offsets[-1] > 0.05 and np.all(np.diff(offsets) >= -1e-12)  # the fork keeps going down
