"""Tracking a pallet that rests on the surface while the fork withdraws (``prior_T_o_pallet``).

The pallet was lowered onto a 3 deg "up" surface with the fork aligned to it and lowered
15 mm further. At the start of withdrawal the tracker (fork-carried prediction) gives the
pallet's pose in o; the chassis then reverses by ``d`` along the fork's line, and a pallet
fixed in the world appears ``d`` further along x of the new o. The prior handed to
``update`` is the estimate at withdrawal start moved by the odometry's travel.

Tolerances: the brief's 2 mm / 0.05 deg for the resting pose, 2 mm for a drag or an
odometry error showing in ``T_o_pallet``.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.kinematics import ForkState, make_kinematics, se3
from palletrack.synthetic import (
    DepthNoise,
    displaced_pallet_pose,
    ground_plane,
    ground_truth,
    make_synthetic_camera,
    pallet_model,
    support_plane,
)
from palletrack.tracking import MalformedInput, make_tracker

CFG = load_config()
KIN = make_kinematics(CFG)
P = CFG.pallet
TILT0 = math.radians(-3.0)  # fork aligned with the 3 deg "up" surface
STATE0 = ForkState(reach=0.1, fork_height=1.0, tilt=0.0, limit_switch=True)
STATE_W0 = ForkState(reach=0.1, fork_height=0.9, tilt=TILT0, limit_switch=False, odometry=0.0)
T_REST_W0 = displaced_pallet_pose(KIN.T_o_pallet(STATE_W0), 0.0, 0.015)  # rests 15 mm above the fork's carry pose


@lru_cache(maxsize=None)
def model(load):
    return pallet_model(P.length_m, P.width_m, P.height_m, P.deck_thickness_m, load=load)


def render(load, state, T_o_pallet, seed, planes=None):
    cam = make_synthetic_camera(CFG, DepthNoise(sigma_m=0.002), seed=seed)
    planes = [support_plane(T_o_pallet, P.height_m)] if planes is None else planes
    return cam.render(KIN.T_o_rgbd(state), model(load), T_o_pallet, planes)


@lru_cache(maxsize=None)
def frames_before_withdrawal(load):
    """The start frame (carried, ground below) and the frame at the start of withdrawal."""
    return (
        render(load, STATE0, KIN.T_o_pallet(STATE0), seed=100, planes=[ground_plane()]),
        render(load, STATE_W0, T_REST_W0, seed=1),
    )


def withdrawn(d: float) -> ForkState:
    """The fork after reversing ``d`` along the line through it at TILT0 (the controller's
    withdrawal: backing out by w changes the height by w tan(tilt0))."""
    return ForkState(reach=0.1, fork_height=STATE_W0.fork_height + d * math.tan(TILT0), tilt=TILT0, limit_switch=False, odometry=-d)


def moved_back(T_o_pallet: np.ndarray, d: float) -> np.ndarray:
    """A world-fixed pose seen from the chassis after it reversed by ``d``."""
    return se3.translation(d, 0.0, 0.0) @ T_o_pallet


def tracker_at_withdrawal(load):
    """A tracker started on the carried pallet and its estimate of the resting pallet at the
    start of withdrawal (fork-carried prediction, as while aligning)."""
    f0, f_w0 = frames_before_withdrawal(load)
    tracker = make_tracker(CFG)
    tracker.start(f0, STATE0)
    est0 = tracker.update(f_w0, STATE_W0)
    assert est0.valid, est0.reason
    return tracker, est0


def pose_error_mm_deg(T_est, T_true):
    E = se3.invert(T_true) @ T_est
    return 1000 * np.abs(E[:3, 3]), math.degrees(se3.rotation_angle(E))


@pytest.mark.parametrize("load", ["carton", "none"])
@pytest.mark.parametrize("d", [0.1, 0.3, 0.5])
def test_resting_pallet_stays_where_it_rests(load, d):
    tracker, est0 = tracker_at_withdrawal(load)
    state = withdrawn(d)
    T_true = moved_back(T_REST_W0, d)
    prior = moved_back(est0.T_o_pallet, -state.odometry)
    est = tracker.update(render(load, state, T_true, seed=2 + int(10 * d)), state, prior_T_o_pallet=prior)
    assert est.valid, est.reason
    dxyz, dangle = pose_error_mm_deg(est.T_o_pallet, T_true)
    assert dxyz.max() <= 2.0 and dangle <= 0.05, (dxyz, dangle)
    # relative tilt and height keep their meaning: against the current fork
    truth = ground_truth(KIN, state, STATE0, T_true)
    assert abs(math.degrees(est.relative_tilt - truth.relative_tilt)) <= 0.05
    assert abs(est.height_offset - truth.height_offset) <= 2e-3
    assert truth.height_offset == pytest.approx(0.015 - d * math.tan(TILT0), abs=1e-3)  # the fork backs out downhill


@pytest.mark.parametrize("d", [0.1, 0.5])
def test_a_drag_of_10_mm_shows_in_the_estimated_pose(d):
    """The pallet followed the fork back by 10 mm: the estimate is 10 mm nearer than the
    world-fixed prior (and within 2 mm of the truth)."""
    tracker, est0 = tracker_at_withdrawal("carton")
    state = withdrawn(d)
    T_true = moved_back(T_REST_W0, d - 0.010)
    prior = moved_back(est0.T_o_pallet, d)
    est = tracker.update(render("carton", state, T_true, seed=7), state, prior_T_o_pallet=prior)
    assert est.valid, est.reason
    shift = est.T_o_pallet[:3, 3] - prior[:3, 3]
    assert 1000 * shift[0] == pytest.approx(-10.0, abs=2.0)
    assert abs(1000 * shift[2]) <= 2.0
    assert pose_error_mm_deg(est.T_o_pallet, T_true)[0].max() <= 2.0


@pytest.mark.parametrize("error", [0.05, -0.05])
def test_an_odometry_error_of_50_mm_shows_as_50_mm(error):
    """Odometry over- (or under-) reports the travel by 50 mm: the prior is 50 mm off, the
    estimate is where the pallet really is."""
    tracker, est0 = tracker_at_withdrawal("carton")
    d = 0.3
    state = withdrawn(d)
    T_true = moved_back(T_REST_W0, d)
    prior = moved_back(est0.T_o_pallet, d + error)  # what the odometry makes of it
    est = tracker.update(render("carton", state, T_true, seed=8), state, prior_T_o_pallet=prior)
    assert est.valid, est.reason
    assert 1000 * (prior[0, 3] - est.T_o_pallet[0, 3]) == pytest.approx(1000 * error, abs=2.0)
    assert pose_error_mm_deg(est.T_o_pallet, T_true)[0].max() <= 2.0


def test_the_prior_is_checked_and_the_carried_warm_start_kept():
    tracker, est0 = tracker_at_withdrawal("carton")
    state = withdrawn(0.1)
    frame = render("carton", state, moved_back(T_REST_W0, 0.1), seed=9)
    with pytest.raises(MalformedInput, match="prior_T_o_pallet"):
        tracker.update(frame, state, prior_T_o_pallet=np.eye(3))
    with pytest.raises(MalformedInput, match="prior_T_o_pallet"):
        tracker.update(frame, state, prior_T_o_pallet=np.full((4, 4), np.nan))
    # an invalid estimate carries NaN for the pose
    gone = tracker.update(np.full((576, 640, 3), np.nan, dtype=np.float32), state, prior_T_o_pallet=moved_back(est0.T_o_pallet, 0.1))
    assert not gone.valid and np.isnan(gone.T_o_pallet).all()
