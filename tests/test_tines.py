"""Points on the tines are kept out of what the tracker registers (tracking.tines)."""

import numpy as np

from palletrack.config import load_config
from palletrack.kinematics import ForkState, make_kinematics, se3
from palletrack.tracking.tines import off_tines

KIN = make_kinematics(load_config())
G = KIN.geometry


def test_points_on_either_tine_are_dropped_and_the_pallet_kept():
    state = ForkState(reach=0.1, fork_height=1.0, tilt=0.03, limit_switch=True)
    T_C_fork = KIN.T_C_fork(state)
    y = G.tine_spacing / 2
    fork_pts = np.array([
        [0.05, y, -0.01],            # on the left tine near the heel
        [0.9, -y, -G.tine_thickness / 2],  # inside the right tine
        [0.3, 0.0, -0.02],           # between the tines (a pallet's stringer or bottom board)
        [0.3, y, 0.03],              # on top of the tine: the pallet's deck
        [G.tine_length + 0.05, y, -0.01],  # past the tips
    ])
    keep = off_tines(se3.transform_points(T_C_fork, fork_pts), T_C_fork, G.tine_length, G.tine_width,
                     G.tine_thickness, G.tine_spacing)
    assert keep.tolist() == [False, False, True, True, True]
