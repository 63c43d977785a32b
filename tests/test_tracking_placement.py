"""The pallet's placement on the fork, measured at ``start`` (issue 8): a pallet not pushed
fully onto the tines, off-centre and turned, seen by the synthetic camera.

With the gazing point (the pallet's top-surface centre) taken at the configured placement,
a pallet 8 cm further out that tips relative to the fork shows a height offset several mm
off (more than the witness's 3 mm release threshold); with the placement measured it is
back within a millimetre.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.kinematics import ForkState, make_kinematics, pallet_relative_to_fork, se3
from palletrack.synthetic import DepthNoise, displaced_pallet_pose, ground_plane, make_synthetic_camera, pallet_model, support_plane
from palletrack.tracking import make_tracker
from palletrack.tracking.placement import PlacementParams, measure_placement

CFG = load_config()
KIN = make_kinematics(CFG)
P = CFG.pallet
STATE0 = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)
MISPLACED = (0.08, 0.02, 2.0)  # dx further out (m), dy to the left (m), yaw (deg)


def true_T_fork_pallet(dx: float, dy: float, yaw_deg: float) -> np.ndarray:
    """Where the pallet really sits: the configured placement moved and turned (as the
    simulator's ``sim.faults.pallet_offset_m`` / ``pallet_yaw_deg`` place it)."""
    return se3.translation(dx, dy, 0.0) @ KIN.T_fork_pallet @ se3.rot_z(math.radians(yaw_deg))


@lru_cache(maxsize=None)
def model(load: str):
    return pallet_model(P.length_m, P.width_m, P.height_m, P.deck_thickness_m, load=load)


def start_frame(load: str, placement, seed: int = 3) -> np.ndarray:
    cam = make_synthetic_camera(CFG, DepthNoise.like_simulator(CFG), seed=seed)
    return cam.render(KIN.T_o_rgbd(STATE0), model(load), KIN.T_o_fork(STATE0) @ true_T_fork_pallet(*placement), [ground_plane()])


def tipped_frame(load: str, placement, *, descent=0.1, tilt_deg=-2.0, pitch_deg=3.0, rise=0.01, seed=4):
    """The fork lowered and tilted, the pallet tipped over its far bottom edge relative to the
    fork and risen off it, resting on a surface; returns the cloud, the state and the true
    height offset and relative tilt (against where the fork would really carry it)."""
    state = ForkState(reach=STATE0.reach, fork_height=STATE0.fork_height - descent, tilt=math.radians(tilt_deg), limit_switch=False)
    T_o_fork = KIN.T_o_fork(state)
    carried = T_o_fork @ true_T_fork_pallet(*placement)
    T = displaced_pallet_pose(carried, math.radians(pitch_deg), rise, pivot_x=P.length_m / 2, pivot_z=-P.height_m)
    cam = make_synthetic_camera(CFG, DepthNoise.like_simulator(CFG), seed=seed)
    points_C = cam.render(KIN.T_o_rgbd(state), model(load), T, [support_plane(T, P.height_m)])
    return points_C, state, pallet_relative_to_fork(T_o_fork, T, carried)


@pytest.mark.parametrize("load", ["carton", "none", "irregular"])
@pytest.mark.parametrize("placement", [(0.0, 0.0, 0.0), MISPLACED, (0.05, -0.03, -2.0)])
def test_start_measures_where_the_pallet_sits_on_the_fork(load, placement):
    tracker = make_tracker(CFG)
    found = tracker.start(start_frame(load, placement), STATE0)
    assert found is tracker.placement and found.measured, found.reason
    dx, dy, yaw = placement
    assert abs(found.dx - dx) < 0.01 and abs(found.dy - dy) < 0.01, (found.dx, found.dy)
    assert abs(math.degrees(found.yaw) - yaw) < 0.5, math.degrees(found.yaw)
    T = found.T_fork_pallet @ se3.invert(true_T_fork_pallet(*placement))
    assert np.linalg.norm(T[:3, 3]) < 0.01 and math.degrees(se3.rotation_angle(T)) < 0.5


@pytest.mark.parametrize("load", ["carton", "none"])
def test_the_height_offset_of_a_misplaced_pallet_is_measured_at_its_true_centre(load):
    """Misplaced 8 cm out, 2 cm left, 2 deg turned, tipped 3 deg relative to the fork and 10
    mm up: the height offset is within 1 mm of the truth with the placement measured; the
    configured placement is several mm off (what the measurement is for)."""
    points0 = start_frame(load, MISPLACED)
    points, state, truth = tipped_frame(load, MISPLACED)
    errors = {}
    for name, params in (("measured", PlacementParams()), ("configured", None)):
        tracker = make_tracker(CFG)
        tracker.placement_params = params
        tracker.start(points0, STATE0)
        est = tracker.update(points, state)
        assert est.valid, est.reason
        assert abs(math.degrees(est.relative_tilt - truth.relative_tilt)) < 0.05
        errors[name] = abs(est.height_offset - truth.height_offset)
    assert errors["measured"] < 1e-3, errors
    assert errors["configured"] > 3e-3, errors


def test_a_deck_out_of_view_keeps_the_configured_placement_and_says_why():
    tracker = make_tracker(CFG)
    points = start_frame("carton", MISPLACED)
    # nothing at the deck's height: the band holds no points
    T_fork_C = se3.invert(KIN.T_C_fork(STATE0))
    z = se3.transform_points(T_fork_C, points.reshape(-1, 3))[:, 2].reshape(points.shape[:2])
    blanked = points.copy()
    blanked[np.abs(z - P.deck_thickness_m) < 0.03] = np.nan
    found = measure_placement(blanked, KIN.T_C_fork(STATE0), KIN, tracker.camera)
    assert not found.measured and "near edge is not seen" in found.reason
    assert np.array_equal(found.T_fork_pallet, KIN.T_fork_pallet)
    assert (found.dx, found.dy, found.yaw) == (0.0, 0.0, 0.0)


@pytest.mark.slow
def test_closed_loop_a_loaded_pallet_8_cm_out_and_2_cm_off_centre_completes():
    """The simulator's pallet placed 8 cm further out and 2 cm left of the configured
    placement (paper-truck-3, 500 kg carton, 4 deg up; an empty pallet that far out does not
    press the heel switch at all): the tracker measures the placement on the simulator's
    camera and the run completes without drag (the physics' outcome)."""
    import re

    from palletrack.experiments.runner import run_scenario

    r = run_scenario(load_config(), "paper-truck-3", extra_overrides=["sim.faults.pallet_offset_m=[0.08,0.02]", "tracker.num_threads=1"])
    assert r.record.outcome == "completed", (r.record.outcome, r.record.outcome_reason)
    assert r.record.drag_mm <= 5.0
    started = next(e for _, e in r.record.events if e.startswith("tracking started"))
    dx, dy = (float(v) / 1000 for v in re.search(r"pallet ([+-]\d+) mm along the tines, ([+-]\d+) mm left", started).groups())
    assert abs(dx - 0.08) < 0.01 and abs(dy - 0.02) < 0.01, started
