"""Tall loads (issue 14): the adaptive crop, the integrity checks, and their contract.

- On tall loads over the lift range, no *valid* estimate is off by more than 0.25 deg (the
  controller's threshold); a single camera may say invalid instead.
- A failed integrity check makes the estimate invalid, with the check's reason; a valid
  estimate always passed them (the accuracy suite in test_tracking.py checks that none of
  its cases raises a false alarm).
- The load's extent is measured at start; a top closer than the camera's minimum range is
  reported as not seen, and tracking stays accurate on what the camera did see.
- With the defaults, one camera does not start on a load taller than
  ``tracker.load_check_required_above_m`` or whose top it cannot see (a lean would go
  unseen); the tests of the crop and the checks on tall loads switch that off.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.kinematics import ForkState, make_camera, make_kinematics, se3
from palletrack.synthetic import (
    DepthNoise,
    descent_sequence,
    displaced_frame,
    ground_plane,
    load_model,
    make_synthetic_camera,
    pallet_model,
    tall_load_descent,
)
from palletrack.tracking import PalletTracker, make_tracker, tracker_kwargs
from palletrack.tracking.extract import pallet_motion
from palletrack.tracking.integrity import Check, Integrity, IntegrityParams

CFG = load_config()
KIN = make_kinematics(CFG)
P = CFG.pallet
NOISE = DepthNoise.like_simulator(CFG)
LIMIT_DEG = 0.25  # the controller's tilt threshold


@lru_cache(maxsize=None)
def box_model(height):
    return pallet_model(P.length_m, P.width_m, P.height_m, P.deck_thickness_m, load="box", load_size=(1.0, 1.0, height))


@lru_cache(maxsize=None)
def descent(height, start_height, num_frames, mode="pivot"):
    cam = make_synthetic_camera(CFG, NOISE, seed=num_frames)
    return tuple(tall_load_descent(KIN, cam, box_model(height), P.height_m, start_height, num_frames, mode))


def tracker(**changes) -> PalletTracker:
    """The configured tracker, accepting tall loads (``tall_load=None``) unless told."""
    kwargs = {**tracker_kwargs(CFG), "tall_load": None}
    if "adaptive" in changes:
        kwargs["crop_settings"] = replace(kwargs["crop_settings"], adaptive=changes.pop("adaptive"))
    kwargs.update(changes)
    return PalletTracker(KIN, make_camera(CFG), **kwargs)


def tilt_errors(tr: PalletTracker, frames):
    """(valid, relative-tilt error in deg of the fit behind the estimate) per update."""
    tr.start(frames[0].points_C, frames[0].state)
    out = []
    for f in frames[1:]:
        est = tr.update(f.points_C, f.state)
        reg = tr.last_registration
        m = pallet_motion(reg.T_C_P, KIN.T_o_rgbd(f.state), KIN.T_C_fork(f.state), KIN.T_fork_pallet, 0.0)
        out.append((est, math.degrees(m.relative_tilt - f.truth.relative_tilt)))
    return out


# ----------------------------------------------------------------------------- tall loads
GRID = [(h, h0, n) for h in (1.2, 1.6) for h0 in (0.3, 0.8, 1.5) for n in (2, 5)]


@pytest.mark.parametrize("height,start_height,num_frames", GRID, ids=lambda v: str(v))
def test_no_valid_estimate_on_a_tall_load_is_off_by_more_than_the_threshold(height, start_height, num_frames):
    """N = 2 is the whole 0.2 m descent and 3 deg of tilt in one jump (frames dropped):
    ICP can then settle on a wrong pose; that frame must come out invalid, not wrong."""
    for est, err in tilt_errors(tracker(), descent(height, start_height, num_frames)):
        if est.valid:
            assert abs(err) <= LIMIT_DEG, (err, est.integrity)
            assert est.integrity.ok and est.integrity.score <= 1.0
        else:
            assert est.reason


def test_without_the_checks_the_same_jump_gives_a_wrong_valid_estimate():
    """What the checks guard against: the fixed 1.0 m crop on a 1.2 m load, one jump."""
    (est, err), = tilt_errors(tracker(adaptive=False, integrity=IntegrityParams(enabled=False)), descent(1.2, 0.3, 2))
    assert est.valid and abs(err) > 1.0
    assert est.integrity.reason == "integrity checks disabled"
    # the checks alone (fixed crop) turn it into an invalid frame, naming the residuals
    (est, err), = tilt_errors(tracker(adaptive=False), descent(1.2, 0.3, 2))
    assert not est.valid and est.reason.startswith("integrity check failed: residuals")
    assert est.integrity.score > 1.0 and abs(err) > 1.0


def test_tall_load_descents_in_small_steps_stay_accurate():
    """At camera rate (20 frames for the 0.2 m) the estimates are valid and within the
    tracker's 2 mm-noise tolerance, 0.05 deg."""
    for height, start_height in ((1.2, 0.3), (1.6, 1.5)):
        results = tilt_errors(tracker(), descent(height, start_height, 20, "land"))
        assert all(est.valid for est, _ in results), [est.reason for est, _ in results if not est.valid]
        assert max(abs(err) for _, err in results) <= 0.05


# ----------------------------------------------------------------------------- load extent
@pytest.mark.parametrize("load,height,expected", [("none", None, 0.0), ("carton", None, 0.75), ("box", 1.2, 1.2)])
def test_the_load_extent_is_measured_at_start(load, height, expected):
    state = ForkState(reach=0.1, fork_height=0.5, tilt=0.0, limit_switch=True)
    model = box_model(height) if load == "box" else pallet_model(P.length_m, P.width_m, P.height_m, P.deck_thickness_m, load=load)
    frame = make_synthetic_camera(CFG, NOISE, seed=4).render(KIN.T_o_rgbd(state), model, KIN.T_o_pallet(state), [ground_plane()])
    tr = tracker()
    tr.start(frame, state)
    ext = tr.load_extent
    assert ext.top_seen and ext.reason is None
    assert ext.top == pytest.approx(expected, abs=0.01)
    # the update crop reaches the load's top plus the margins, not a fixed metre
    lo, hi = tr.reference.bounds()
    assert hi[2] == pytest.approx(expected, abs=0.02)


def test_a_load_top_closer_than_the_minimum_range_is_reported_and_tracking_stays_accurate():
    """A 1.0 m box with the fork at 1.8 m: its top is 0.18 m under the camera (range starts
    at 0.5 m). The camera sees the load up to about 0.7 m above the deck; the reference and
    the crop end there; the material that comes into range as the camera goes down (half
    the fork's travel) is left out of the registration."""
    frames = descent(1.0, 1.8, 5)
    tr = tracker()
    results = tilt_errors(tr, frames)
    ext = tr.load_extent
    assert not ext.top_seen and "minimum range" in ext.reason
    assert 0.5 < ext.top < 0.9
    assert all(est.valid for est, _ in results)
    assert max(abs(err) for _, err in results) <= 0.05
    # Carried down (no landing), the load moves away from the camera and more of it comes
    # into range each frame: those points are dropped (fewer than the 5000 sampled are
    # registered, more so the further down), and the estimate stays on the pallet.
    cam = make_synthetic_camera(CFG, NOISE, seed=1)
    carried = list(descent_sequence(KIN, cam, box_model(1.0), P.height_m, start_height=1.8, descent=0.2, speed=0.05, rate_hz=1.0, landing_fraction=1.0))
    results = tilt_errors(tracker(), carried)
    registered = [est.num_measured for est, _ in results]
    assert registered == sorted(registered, reverse=True) and registered[-1] < 0.8 * CFG.tracker.num_measured_points
    assert all(est.valid for est, _ in results) and max(abs(err) for _, err in results) <= 0.05


def start_frame(model, fork_height):
    state = ForkState(reach=0.1, fork_height=fork_height, tilt=0.0, limit_switch=True)
    return make_synthetic_camera(CFG, NOISE, seed=4).render(KIN.T_o_rgbd(state), model, KIN.T_o_pallet(state), [ground_plane()]), state


@pytest.mark.parametrize("height,fork_height,seen", [(1.2, 0.5, True), (1.0, 1.8, False)])
def test_one_camera_does_not_start_on_a_load_that_may_be_tall(height, fork_height, seen):
    """The defaults (``tracker.load_check_required_above_m`` = 1.0 m): a 1.2 m box, or a
    1.0 m box whose top is closer to the camera than its range starts, could lean unseen;
    the start is refused, naming the load and the way out. With the key null it starts."""
    from palletrack.tracking.pallet_layer import LoadCheckUnavailable

    frame, state = start_frame(box_model(height), fork_height)
    tr = make_tracker(CFG)
    with pytest.raises(LoadCheckUnavailable) as e:
        tr.start(frame, state)
    assert not tr.started
    msg = str(e.value)
    assert ("reaches 1.2" if seen else "top is not seen") in msg and "load_check_required_above_m: null" in msg
    assert "mast-guard.yaml" in msg
    tr = make_tracker(load_config(overrides=["tracker.load_check_required_above_m=null"]))
    tr.start(frame, state)
    assert tr.started and tr.load_extent.top_seen is seen


def test_with_a_fixed_crop_a_load_reaching_its_top_counts_as_not_seen():
    """``adaptive_crop: false`` searches the column only up to the fixed crop's top (1.0 m):
    a 1.5 m load reaches it, so its top is not seen and the start is refused; a 0.75 m
    carton is under it and starts."""
    from palletrack.tracking.pallet_layer import LoadCheckUnavailable

    fixed = tracker(adaptive=False, tall_load=CFG.tracker.load_check_required_above_m)
    frame, state = start_frame(box_model(1.5), 0.5)
    with pytest.raises(LoadCheckUnavailable, match="top is not seen"):
        fixed.start(frame, state)
    frame, state = start_frame(pallet_model(P.length_m, P.width_m, P.height_m, P.deck_thickness_m, load="carton"), 0.5)
    fixed.start(frame, state)
    assert fixed.started and fixed.load_extent.top_seen


@pytest.mark.parametrize("height", [None, 0.8])
def test_one_camera_starts_on_loads_as_tall_as_the_papers_at_low_and_high_lifts(height):
    """Loads as tall as the paper's (its cage: 0.8 m; the synthetic carton: 0.75 m) stay
    under the limit and in view from a truck's deck (0.5 m) up to a 1.5 m bed."""
    model = pallet_model(P.length_m, P.width_m, P.height_m, P.deck_thickness_m, load="carton") if height is None else box_model(height)
    for fork_height in (0.5, 1.0, 1.5):
        frame, state = start_frame(model, fork_height)
        tr = make_tracker(CFG)
        tr.start(frame, state)
        assert tr.load_extent.top_seen and tr.load_extent.top < 0.9, (fork_height, tr.load_extent)


# ----------------------------------------------------------------------------- a load that moved
def test_a_load_leaning_on_its_pallet_is_caught_by_the_parts_check():
    """The load leans back 1 deg on its pallet (about its near bottom edge): the joint fit
    follows the load by about 0.85 deg; the pallet's own deck disagrees and the estimate is
    invalid. The same scene with the load in place is valid."""
    pallet = pallet_model(P.length_m, P.width_m, P.height_m, P.deck_thickness_m, load="none")
    load = load_model(P.length_m, P.width_m, "carton")
    state0 = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)
    T0 = KIN.T_o_pallet(state0)
    f0 = make_synthetic_camera(CFG, DepthNoise(sigma_m=0.002), seed=100).render(KIN.T_o_rgbd(state0), pallet, T0, [ground_plane()], others=[(load, T0)])
    edge = se3.translation(load.bounds()[0][0], 0.0, 0.0)
    results = {}
    for lean_deg in (0.0, 1.0):
        T_P_load = edge @ se3.rot_y(-math.radians(lean_deg)) @ se3.invert(edge)
        cam = make_synthetic_camera(CFG, DepthNoise(sigma_m=0.002), seed=3)
        f = displaced_frame(KIN, cam, pallet, P.height_m, state0, 0.15, 0.0, 0.0, 0.04, others=[(load, T_P_load)])
        tr = make_tracker(CFG)
        tr.start(f0, state0)
        results[lean_deg] = tr.update(f.points_C, f.state)
    assert results[0.0].valid and results[0.0].integrity.ok
    bad = results[1.0]
    assert not bad.valid and "parts" in bad.reason and "disagree" in bad.reason
    parts = next(c for c in bad.integrity.checks if c.name == "parts")
    assert parts.failed and math.degrees(parts.value) > 0.5


# ----------------------------------------------------------------------------- the contract
def test_integrity_score_is_the_worst_ratio_of_the_checks_that_could_judge():
    a = Check("residuals", 1.0, 2.5)
    b = Check("parts", 0.004, 0.008, note="disagree")
    c = Check("parts", float("nan"), 0.008, applicable=False, note="cannot resolve")
    ok = Integrity.of((a, c))
    assert ok.ok and ok.score == pytest.approx(0.4) and ok.reason is None
    bad = Integrity.of((a, Check("parts", 0.016, 0.008, note="disagree")))
    assert not bad.ok and bad.score == pytest.approx(2.0) and bad.reason == "parts: disagree"
    assert Integrity.of((b,)).ok  # exactly at the threshold passes
    nothing = Integrity.of((c,))
    assert nothing.ok and math.isnan(nothing.score) and "no check" in nothing.reason
    assert not Integrity.not_checked().ok


def test_an_invalid_frame_carries_no_passed_integrity():
    tr = tracker()
    frames = descent(1.2, 0.8, 5)
    tr.start(frames[0].points_C, frames[0].state)
    est = tr.update(np.full((576, 640, 3), np.nan, dtype=np.float32), frames[1].state)
    assert not est.valid and not est.integrity.ok and math.isnan(est.integrity.score)
    good = tr.update(frames[1].points_C, frames[1].state)
    assert good.valid and good.integrity.ok and [c.name for c in good.integrity.checks] == ["residuals", "parts"]
    assert tr.baseline.rmse > 0 and tr.baseline.num_points > 1000
