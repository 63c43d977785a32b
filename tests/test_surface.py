"""The landing surface measured around the carried pallet (tracking.surface), against
synthetic frames with a known surface."""

import math

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.kinematics import ForkState, make_kinematics
from palletrack.synthetic import DepthNoise, make_synthetic_camera
from palletrack.synthetic.scene import Plane, ground_plane, pallet_model
from palletrack.tracking.surface import estimate_surface

DEG = math.pi / 180
CFG = load_config()
KIN = make_kinematics(CFG)
P = CFG.pallet
SIZE = (P.length_m, P.width_m, P.height_m)
MODEL = pallet_model(P.length_m, P.width_m, P.height_m, P.deck_thickness_m, load="carton")


def inclined(x0: float, z0: float, pitch: float) -> Plane:
    """z = z0 + (x - x0) * tan(-pitch): tilt convention, negative pitch rises away."""
    b = -math.tan(pitch)
    return Plane(np.array([x0, 0.0, z0]), np.array([-b, 0.0, 1.0]))


def frame(pitch, clearance, fork_height=1.2, sigma=0.002, seed=1, with_ground=True):
    state = ForkState(reach=0.1, fork_height=fork_height, tilt=0.0, limit_switch=True)
    T_o_pallet = KIN.T_o_pallet(state)
    c = T_o_pallet[:3, 3]
    z_surface = c[2] - P.height_m - clearance
    planes = [inclined(c[0], z_surface, pitch)]
    if with_ground:
        planes.append(ground_plane(0.0))
    cam = make_synthetic_camera(CFG, DepthNoise(sigma_m=sigma), seed=seed)
    return cam.render(KIN.T_o_rgbd(state), MODEL, T_o_pallet, planes), KIN.T_o_rgbd(state), T_o_pallet


@pytest.mark.parametrize("pitch_deg, clearance", [(-3.0, 0.15), (2.0, 0.25), (0.0, 0.08), (-5.0, 0.30)])
def test_surface_height_and_pitch_are_measured_before_contact(pitch_deg, clearance):
    pts, T_o_C, T_o_pallet = frame(pitch_deg * DEG, clearance)
    s = estimate_surface(pts, T_o_C, T_o_pallet, SIZE)
    assert s.valid, s.reason
    assert abs(s.pitch - pitch_deg * DEG) < 0.1 * DEG
    assert abs(s.clearance - clearance) < 0.005
    assert abs(s.roll) < 0.1 * DEG


def test_the_highest_plane_below_the_pallet_wins_over_the_ground():
    # a bed 1 m above the ground is what the pallet lands on, though the ground shows more
    pts, T_o_C, T_o_pallet = frame(-2.0 * DEG, 0.10, fork_height=1.2)
    s = estimate_surface(pts, T_o_C, T_o_pallet, SIZE)
    assert s.valid and abs(s.clearance - 0.10) < 0.005
    pts, T_o_C, T_o_pallet = frame(-2.0 * DEG, 0.10, with_ground=False)
    alone = estimate_surface(pts, T_o_C, T_o_pallet, SIZE)
    assert abs(alone.pitch - s.pitch) < 0.05 * DEG


def test_no_surface_in_view_is_invalid_with_a_reason():
    pts, T_o_C, T_o_pallet = frame(0.0, 0.1)
    s = estimate_surface(np.full_like(pts, np.nan), T_o_C, T_o_pallet, SIZE)
    assert not s.valid and "no valid points" in s.reason and math.isnan(s.pitch)
    # only the pallet itself (nothing below it): invalid, not a plane through the pallet
    cam = make_synthetic_camera(CFG, DepthNoise(sigma_m=0.002), seed=2)
    alone = cam.render(T_o_C, MODEL, T_o_pallet, [])
    s = estimate_surface(alone, T_o_C, T_o_pallet, SIZE)
    assert not s.valid and s.reason
