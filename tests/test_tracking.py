"""PalletTracker against ground truth from the synthetic camera, and its failure modes.

Accuracy tolerances are the issue's: with sigma = 2 mm depth noise |relative_tilt error|
<= 0.05 deg and |height_offset error| <= 1.5 mm; with sigma = 5 mm, 0.10 deg and 3 mm (the
controller's threshold is 0.25 deg, so the estimate must be several times better). They
hold over pallet pitch changes of +-6 deg relative to the fork, height offsets of 0-80 mm,
fork descents up to 300 mm and fork tilt changes of +-5 deg since ``start``: the corners
and the centre of that range, plus seeded random cases.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from palletrack.config import ConfigError, load_config
from palletrack.kinematics import ForkState, make_kinematics, se3
from palletrack.synthetic import (
    ACCURACY_CORNERS,
    DepthNoise,
    accuracy_random_cases,
    descent_sequence,
    displaced_frame,
    displaced_pallet_pose,
    ground_plane,
    ground_truth,
    make_synthetic_camera,
    pallet_model,
    support_plane,
)
from palletrack.tracking import MalformedInput, PalletTracker, TooFewPoints, TrackerNotStarted, TrackingEstimate, make_tracker

CFG = load_config()
KIN = make_kinematics(CFG)
P = CFG.pallet
STATE0 = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)
TOL = {0.002: (0.05, 1.5e-3), 0.005: (0.10, 3.0e-3)}  # sigma -> (deg, m), from the issue


@lru_cache(maxsize=None)
def model(load):
    return pallet_model(P.length_m, P.width_m, P.height_m, P.deck_thickness_m, load=load)


@lru_cache(maxsize=None)
def start_frame(load: str, sigma: float) -> np.ndarray:
    cam = make_synthetic_camera(CFG, DepthNoise(sigma_m=sigma), seed=100)
    return cam.render(KIN.T_o_rgbd(STATE0), model(load), KIN.T_o_pallet(STATE0), [ground_plane()])


def case(load, sigma, descent, tilt_deg, pitch_deg, offset, *, pivot_x=0.0, roll_deg=0.0, seed=1):
    """A frame after the fork went down and tilted, the pallet displaced; its truth.
    ``offset`` is the total rise of the pallet centre (the pivot's share included)."""
    cam = make_synthetic_camera(CFG, DepthNoise(sigma_m=sigma), seed=seed)
    f = displaced_frame(KIN, cam, model(load), P.height_m, STATE0, descent, tilt_deg, pitch_deg, offset, pivot_x=pivot_x, roll_deg=roll_deg)
    return f.points_C, f.state, f.truth, f.T_o_pallet


def track(frame0, frame, state, cfg=CFG) -> TrackingEstimate:
    tracker = make_tracker(cfg)
    tracker.start(frame0, STATE0)
    return tracker.update(frame, state)


def assert_accurate(est: TrackingEstimate, truth, sigma):
    tol_deg, tol_m = TOL[sigma]
    assert est.valid, est.reason
    assert abs(math.degrees(est.relative_tilt - truth.relative_tilt)) <= tol_deg
    assert abs(est.height_offset - truth.height_offset) <= tol_m
    # roll and the pitch change in o rest on the same surfaces: same tolerance
    assert abs(math.degrees(est.relative_roll - truth.relative_roll)) <= tol_deg
    assert abs(math.degrees(est.pallet_tilt_change - truth.pallet_tilt_change)) <= tol_deg
    assert est.converged and est.fitness > 0.9
    # valid means the integrity checks ran and passed (no false alarm on the accuracy suite)
    assert [c.name for c in est.integrity.checks] == ["residuals", "parts"] and est.integrity.score <= 1.0


# ----------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("sigma", [0.002, 0.005], ids=["sigma2mm", "sigma5mm"])
@pytest.mark.parametrize("descent,tilt,pitch,offset", ACCURACY_CORNERS)
def test_accuracy_over_the_corners_of_the_range(sigma, descent, tilt, pitch, offset):
    frame, state, truth, _ = case("carton", sigma, descent, tilt, pitch, offset)
    assert_accurate(track(start_frame("carton", sigma), frame, state), truth, sigma)


@pytest.mark.parametrize("params", accuracy_random_cases(10, seed=7), ids=lambda p: f"{p['load']}-{p['sigma'] * 1000:.0f}mm")
def test_accuracy_random_cases(params):
    """Pallets tipped about their near edge, centre or far edge, with a little roll, on a
    carton or an irregular load (cartons and spheres)."""
    p = dict(params)
    load, sigma = p.pop("load"), p.pop("sigma")
    frame, state, truth, _ = case(load, sigma, p.pop("descent"), p.pop("tilt_deg"), p.pop("pitch_deg"), p.pop("offset"), **p)
    assert_accurate(track(start_frame(load, sigma), frame, state), truth, sigma)


def test_tracks_a_descent_onto_an_inclined_surface():
    """A whole descent, 20 mm of fork travel per frame: carried, landing on a -3 deg surface,
    tipping onto it while the fork tilts half way, resting while the fork goes on down.
    Every frame is valid and within tolerance; warm-started frames need few iterations."""
    cam = make_synthetic_camera(CFG, DepthNoise(sigma_m=0.002), seed=5)
    frames = list(descent_sequence(KIN, cam, model("carton"), P.height_m, descent=0.22, speed=0.1, rate_hz=5.0, surface_pitch=math.radians(-3.0)))
    tracker = make_tracker(CFG)
    tracker.start(frames[0].points_C, frames[0].state)
    estimates = [tracker.update(f.points_C, f.state) for f in frames[1:]]
    for est, f in zip(estimates, frames[1:]):
        assert_accurate(est, f.truth, 0.002)
    assert frames[-1].truth.height_offset > 0.05  # the pallet did come off the fork
    assert math.degrees(estimates[-1].relative_tilt) == pytest.approx(-1.5, abs=0.05)
    assert np.median([e.iterations for e in estimates]) <= 6


@pytest.mark.parametrize("offset_pitch", [(0.0, 0.0), (0.05, 4.0)])
def test_unorganized_input_works_too(offset_pitch):
    """An (N, 3) float64 cloud (no pixel window, no smoothing) still meets the tolerance."""
    offset, pitch = offset_pitch
    frame, state, truth, _ = case("carton", 0.002, 0.2, 2.0, pitch, offset)
    f0 = start_frame("carton", 0.002).reshape(-1, 3).astype(np.float64)
    f1 = frame.reshape(-1, 3).astype(np.float64)
    assert_accurate(track(f0, f1, state), truth, 0.002)


def test_block_pallet_with_an_irregular_load():
    """A four-way block pallet (nine blocks instead of three stringers)."""
    m = pallet_model(P.length_m, P.width_m, P.height_m, P.deck_thickness_m, load="irregular", supports="blocks")
    cam0 = make_synthetic_camera(CFG, DepthNoise(sigma_m=0.002), seed=100)
    f0 = cam0.render(KIN.T_o_rgbd(STATE0), m, KIN.T_o_pallet(STATE0), [ground_plane()])
    state = ForkState(reach=0.1, fork_height=0.95, tilt=math.radians(3.0), limit_switch=True)
    T = displaced_pallet_pose(KIN.T_o_pallet(state), math.radians(-4.0), 0.06)
    frame = make_synthetic_camera(CFG, DepthNoise(sigma_m=0.002), seed=3).render(KIN.T_o_rgbd(state), m, T, [support_plane(T, P.height_m)])
    assert_accurate(track(f0, frame, state), ground_truth(KIN, state, STATE0, T), 0.002)


def test_organized_float64_and_non_contiguous_input():
    """The fast path takes float64 and strided organized clouds alike."""
    frame, state, truth, _ = case("carton", 0.002, 0.1, -2.0, 3.0, 0.02)
    f0 = start_frame("carton", 0.002)
    as64 = track(f0.astype(np.float64), frame.astype(np.float64), state)
    strided = np.full((576, 640, 6), np.nan, dtype=np.float32)
    strided[..., :3] = frame
    view = strided[..., :3]  # same pixels, not C-contiguous
    assert not view.flags.c_contiguous
    est = track(f0, view, state)
    assert_accurate(as64, truth, 0.002)
    assert_accurate(est, truth, 0.002)


def test_small_gicp_gicp_back_end_meets_the_tolerance_too():
    cfg = load_config(overrides=["tracker.registration_type=GICP", "tracker.locked_dofs=[]"])
    for descent, tilt, pitch, offset in [(0.3, 5.0, 6.0, 0.08), (0.15, 0.0, 0.0, 0.04)]:
        frame, state, truth, _ = case("irregular", 0.002, descent, tilt, pitch, offset)
        assert_accurate(track(start_frame("irregular", 0.002), frame, state, cfg), truth, 0.002)


def test_results_do_not_depend_on_the_thread_count():
    """Nearest neighbours, normals and the numpy normal equations are computed point by
    point, so 1 and 2 threads give the same estimate (to rounding)."""
    frame, state, _, _ = case("irregular", 0.002, 0.3, -5.0, 6.0, 0.08)
    f0 = start_frame("irregular", 0.002)
    a = track(f0, frame, state, load_config(overrides=["tracker.num_threads=1"]))
    b = track(f0, frame, state, load_config(overrides=["tracker.num_threads=2"]))
    assert a.valid and b.valid and a.iterations == b.iterations
    np.testing.assert_allclose(a.T_C_correction, b.T_C_correction, atol=1e-12)
    assert a.relative_tilt == pytest.approx(b.relative_tilt, abs=1e-12)


def test_lateral_slide_and_yaw_stay_locked_to_the_fork():
    """y and yaw of the pallet relative to the fork-carried pose are held (README: they are
    barely observable from above); the free DoFs move."""
    frame, state, truth, T = case("carton", 0.002, 0.2, 3.0, 4.0, 0.05)
    tracker = make_tracker(CFG)
    tracker.start(start_frame("carton", 0.002), STATE0)
    est = tracker.update(frame, state)
    T_C_P_pred = KIN.T_C_fork(state) @ tracker.placement.T_fork_pallet  # the carried pose, as measured at start
    D = se3.invert(T_C_P_pred) @ est.T_C_correction @ T_C_P_pred
    assert D[1, 3] == pytest.approx(0.0, abs=1e-9)
    assert math.atan2(D[1, 0], D[0, 0]) == pytest.approx(0.0, abs=1e-9)
    assert D[2, 3] > 0.04
    # the information matrix reports that y and yaw were the weakest directions seen
    w, V = np.linalg.eigh(est.information)
    weakest = {int(np.argmax(np.abs(V[:, 0]))), int(np.argmax(np.abs(V[:, 1])))}
    assert weakest == {2, 4}  # yaw, y in (roll, pitch, yaw, x, y, z)


# ----------------------------------------------------------------------------- bad input
def assert_invalid(est: TrackingEstimate):
    assert isinstance(est, TrackingEstimate)
    assert est.valid is False
    assert isinstance(est.reason, str) and est.reason
    assert math.isnan(est.relative_tilt) and math.isnan(est.height_offset)
    assert math.isnan(est.relative_roll) and math.isnan(est.pallet_tilt_change)


@pytest.fixture(scope="module")
def started():
    tracker = make_tracker(CFG)
    tracker.start(start_frame("carton", 0.002), STATE0)
    return tracker


def test_empty_and_all_nan_and_zero_depth_frames_are_invalid(started):
    state = ForkState(reach=0.1, fork_height=1.0, tilt=0.0, limit_switch=True)
    for frame in (
        np.full((576, 640, 3), np.nan, dtype=np.float32),
        np.zeros((576, 640, 3), dtype=np.float32),
        np.empty((0, 3)),
        np.full((1000, 3), np.inf),
    ):
        est = started.update(frame, state)
        assert_invalid(est)
        assert "too few points" in est.reason and est.num_measured == 0


def test_pallet_gone_or_out_of_the_box_is_invalid(started):
    state = ForkState(reach=0.1, fork_height=1.0, tilt=0.0, limit_switch=True)
    cam = make_synthetic_camera(CFG, DepthNoise(sigma_m=0.002), seed=9)
    # nothing but the ground in front of the truck
    gone = cam.render(KIN.T_o_rgbd(state), model("carton"), KIN.T_o_pallet(state) @ se3.translation(0, 0, -80.0), [ground_plane()])
    assert_invalid(started.update(gone, state))
    # the pallet slid 1.5 m sideways: out of the box, and mostly out of the view
    aside = se3.translation(0.0, 1.5, 0.0) @ KIN.T_o_pallet(state)
    assert_invalid(started.update(cam.render(KIN.T_o_rgbd(state), model("carton"), aside, [ground_plane()]), state))


def test_clutter_in_the_box_is_not_a_pallet(started):
    """Random points filling the pallet's box: registration finds no consistent pose and
    the frame is rejected (low fitness or divergence), never an identity success."""
    state = ForkState(reach=0.1, fork_height=1.0, tilt=0.0, limit_switch=True)
    rng = np.random.default_rng(0)
    box = started.track_box_C(KIN.T_C_fork(state) @ KIN.T_fork_pallet)
    local = rng.uniform(-1.0, 1.0, size=(30000, 3)) * box.half_extents
    clutter = se3.transform_points(box.T_frame_box, local)
    est = started.update(clutter, state)
    assert_invalid(est)
    assert est.num_measured >= CFG.tracker.min_points  # it did try


def test_wrong_input_is_a_programming_error(started):
    """Malformed input raises MalformedInput (a ValueError; a TypeError too for wrong types),
    which a caller can catch apart from the tracker's own bugs."""
    state = ForkState(reach=0.1, fork_height=1.0, tilt=0.0, limit_switch=True)
    for cloud, st, kind in [
        (np.zeros((10, 3), dtype=np.int32), state, TypeError),
        (np.zeros((10, 2)), state, ValueError),
        (np.zeros((576, 640, 4), dtype=np.float32), state, ValueError),
        ([[0.0, 0.0, 1.0]], state, TypeError),
        (np.zeros((10, 3)), (0.1, 1.0, 0.0), TypeError),
        (np.zeros((10, 3)), ForkState(reach=0.1, fork_height=float("nan"), tilt=0.0, limit_switch=True), ValueError),
    ]:
        with pytest.raises(MalformedInput) as err:
            started.update(cloud, st)
        assert isinstance(err.value, kind)


def test_a_bug_inside_update_is_raised_not_turned_into_an_invalid_frame(monkeypatch):
    """Only bad data gives valid=False; an exception from the tracker's own code propagates."""
    import palletrack.tracking.tracker as tracker_module

    tracker = make_tracker(CFG)
    tracker.start(start_frame("carton", 0.002), STATE0)
    frame, state, _, _ = case("carton", 0.002, 0.1, 0.0, 0.0, 0.0)

    def broken(*args, **kwargs):
        raise IndexError("a bug in the solver")

    monkeypatch.setattr(tracker_module, "register", broken)
    with pytest.raises(IndexError, match="a bug in the solver"):
        tracker.update(frame, state)


def test_update_before_start_raises_and_reset_forgets():
    tracker = make_tracker(CFG)
    assert not tracker.started
    with pytest.raises(TrackerNotStarted):
        tracker.update(start_frame("carton", 0.002), STATE0)
    tracker.start(start_frame("carton", 0.002), STATE0)
    assert tracker.started and len(tracker.reference) == CFG.tracker.num_points
    tracker.reset()
    assert not tracker.started
    with pytest.raises(TrackerNotStarted):
        tracker.update(start_frame("carton", 0.002), STATE0)


def test_start_says_how_many_points_it_found_and_needs():
    tracker = make_tracker(CFG)
    with pytest.raises(TooFewPoints, match=r"holds 0 valid points, need at least 500"):
        tracker.start(np.full((576, 640, 3), np.nan, dtype=np.float32), STATE0)
    # 120 points inside the box searched at start (its lower part: the column reaches above the camera)
    box = KIN.pallet_box_C(STATE0, 1.0, 0.03, 0.05)
    pts = se3.transform_points(box.T_frame_box, np.random.default_rng(0).uniform(-0.9, 0.9, (120, 3)) * box.half_extents)
    assert tracker.start_box_C(STATE0).contains(pts).all()
    with pytest.raises(TooFewPoints, match=r"holds 120 valid points, need at least 500") as err:
        tracker.start(pts, STATE0)
    assert err.value.found == 120 and err.value.needed == 500
    assert not tracker.started


def test_a_carried_pallet_reads_zero_not_identity_by_default():
    """Carried rigidly: the estimate is valid, near zero, and comes from a real fit."""
    frame, state, truth, _ = case("irregular", 0.002, 0.3, -5.0, 0.0, 0.0)
    est = track(start_frame("irregular", 0.002), frame, state)
    assert_accurate(est, truth, 0.002)
    assert est.iterations >= 2 and est.num_measured == CFG.tracker.num_measured_points
    assert not np.array_equal(est.T_C_correction, np.eye(4))


# ----------------------------------------------------------------------------- factory / config
def test_make_tracker_builds_from_the_config():
    cfg = load_config(overrides=["tracker.num_points=6000", "tracker.num_threads=1", "tracker.locked_dofs=[y]"])
    tracker = make_tracker(cfg)
    assert isinstance(tracker, PalletTracker)
    assert tracker.num_points == 6000 and tracker.registration.num_threads == 1
    assert tracker.registration.locked_dofs == ("y",)
    assert tracker.registration.rotation_epsilon == pytest.approx(math.radians(cfg.tracker.rotation_epsilon_deg))
    # issue 14's keys: adaptive crop and integrity checks on by default, each can be switched off
    assert tracker.crop_settings.adaptive and tracker.integrity.enabled
    off = make_tracker(load_config(overrides=["tracker.adaptive_crop=false", "tracker.integrity_checks=false",
                                              "tracker.integrity_max_part_deg=1.0"]))
    assert not off.crop_settings.adaptive and not off.integrity.enabled
    assert off.integrity.max_part_disagreement == pytest.approx(math.radians(1.0))


def test_config_rejects_locks_with_gicp_and_unknown_dofs():
    with pytest.raises(ConfigError, match="tracker.locked_dofs"):
        load_config(overrides=["tracker.registration_type=GICP"])
    with pytest.raises(ConfigError, match="tracker.locked_dofs"):
        load_config(overrides=["tracker.locked_dofs=[sideways]"])
