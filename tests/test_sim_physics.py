"""Physics of the simulated unloading scene: each test measures something that could fail.

Weights: W is the weight of the pallet with its load (N). Tolerances say why they are what
they are. Scenarios come from the registry; the scripted controllers here ignore sensors
unless stated (they are stand-ins for issue 5's controller).
"""

import math

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.control import ForkCommand, Phase
from palletrack.kinematics import se3
from palletrack.sim import ScriptedController, Segment, UnloadEnv, run_episode

G = 9.81
DEG = math.radians(1.0)


def lower(v=-0.05, tilt=0.0):
    return ForkCommand(lift_velocity=v, tilt_reference=tilt, drive_velocity=0.0, phase=Phase.LOWERING)


def hold(tilt=0.0):
    return ForkCommand.hold(tilt, Phase.LOWERING)


def weight(env):
    return env.scene.layout.carried_mass * G


def T_fork_pallet(env):
    ph = env.physics
    return se3.invert(ph.T_W_site("fork")) @ ph.T_W_body("pallet")


# --------------------------------------------------------------------------------------
def test_carried_loaded_pallet_drifts_less_than_1mm_in_10s():
    # 500 kg carton on the tines, fork still, 10 s: the pallet must not creep along or off the
    # tines (the pyramidal cone let it creep 8-20 mm on a 3 deg slope; we use elliptic + impratio)
    env = UnloadEnv(load_config(), "paper-truck-3", overrides=["sim.initial.tilt_deg=-3"], camera=False)
    env.reset()
    T0 = T_fork_pallet(env)
    for _ in range(500):
        obs = env.step(hold(math.radians(-3)))
    T1 = T_fork_pallet(env)
    drift = np.linalg.norm(T1[:3, 3] - T0[:3, 3])
    assert drift < 1e-3, f"pallet drifted {1e3 * drift:.3f} mm on the tines in 10 s"
    assert math.degrees(se3.rotation_angle(se3.invert(T0) @ T1)) < 0.05
    assert obs.truth.limit_switch and not obs.truth.touched_down
    env.close()


# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module", params=["paper-truck-3", "paper-truck-1"], ids=["loaded", "empty"])
def wedge_up(request):
    """Horizontal fork lowered onto a 4 deg 'up' floor, well past the touchdown."""
    env = UnloadEnv(load_config(), request.param, overrides=["sim.floor.angle_deg=4"], camera=False)
    obs = env.reset()
    rows = []
    for _ in range(int(8.0 / env.control_period)):  # 0.40 m of lift reference for 0.15 m clearance
        obs = env.step(lower(-0.05))
        rows.append((obs.t, obs.truth, env.actuators.lift_ref))
    out = dict(env=env, rows=rows, W=weight(env), last=obs.truth)
    yield out
    env.close()


def test_horizontal_fork_wedges_on_4deg_up_surface(wedge_up):
    rows, W, tr = wedge_up["rows"], wedge_up["W"], wedge_up["last"]
    assert tr.touched_down
    # tine-pallet contact remains at the heel (top of the tines under the top deck) and at
    # the tips (bottom of the tines on the far bottom board); both carry real load
    assert tr.heel_force > 0.2 * W, tr
    assert tr.tip_force > 0.2 * W, tr
    assert tr.limit_switch
    # ... and it never let go on the way: no chatter of the switch while the pallet turned
    # on its far edge (a 25 kg pallet chattered with stiffer tine contacts)
    assert all(r[1].limit_switch for r in rows)
    # the chain went slack: it cannot push the fork down (max_push_n = 0) ...
    assert abs(tr.lift_force) < 1.0
    # ... so the fork stays put over the last 2 s while its reference goes 0.1 m further down
    h = np.array([r[1].fork_height for r in rows if r[0] > rows[-1][0] - 2.0])
    ref = np.array([r[2] for r in rows if r[0] > rows[-1][0] - 2.0])
    assert ref[0] - ref[-1] > 0.09
    assert np.ptp(h) < 1e-3, f"fork moved {1e3 * np.ptp(h):.2f} mm while wedged"
    assert ref[-1] < h[-1] - 0.05
    # the pallet is stuck part-way: pitched by the pocket's clearance, atan(55 mm / 1.06 m)
    # = 2.97 deg relative to the fork, short of the surface's 4 deg (tolerance: contact softness)
    expected = math.atan((0.100 - 0.045) / 1.06)
    assert tr.relative_tilt == pytest.approx(-expected, abs=0.15 * DEG)
    assert abs(tr.pallet_pitch - tr.surface_pitch) > 0.8 * DEG


def test_fork_tilted_to_the_surface_frees_the_pallet():
    # the same lowering, but with the fork tilted to the surface's -4 deg from the start;
    # stop lowering when the switch opens (the lift's lag carries the tines on by about
    # v * tau = 25 mm, into the middle of the 55 mm pocket clearance) and check that
    # nothing touches the tines any more
    env = UnloadEnv(load_config(), "paper-truck-3", overrides=["sim.floor.angle_deg=4", "sim.initial.tilt_deg=-4"], camera=False)
    obs = env.reset()
    tilt = math.radians(-4)
    h_off = None
    for _ in range(int(10.0 / env.control_period)):
        if h_off is None and obs.truth.touched_down and not obs.state.limit_switch:
            h_off = obs.state.fork_height
        v = -0.05 if h_off is None else 0.0
        obs = env.step(lower(v, tilt))
    tr = obs.truth
    assert h_off is not None, "limit switch never turned off"
    assert not tr.limit_switch
    assert tr.tine_pallet_force < 1.0, tr
    assert tr.pallet_pitch == pytest.approx(tr.surface_pitch, abs=0.1 * DEG)
    env.close()


def test_down_2deg_horizontal_fork_frees_the_heel_first():
    # on a surface falling 2 deg away from the truck the pallet's near end lands first; the
    # heel leaves the top deck (switch off) while the far end still rests on the tips
    env = UnloadEnv(load_config(), "paper-truck-4", camera=False)
    obs = env.reset()
    W = weight(env)
    was_on = obs.truth.limit_switch
    at_release = None
    for _ in range(int(8.0 / env.control_period)):
        obs = env.step(lower(-0.03))
        if was_on and not obs.truth.limit_switch:
            at_release = obs.truth
            break
    assert at_release is not None, "the limit switch never turned off"
    assert at_release.touched_down
    assert at_release.tip_force > 0.3 * W, at_release  # about half the load still on the tips
    assert at_release.heel_force < 0.05 * W
    # the pallet has not reached the surface's angle yet: its far end is still held up
    assert at_release.pallet_pitch < at_release.surface_pitch - 0.5 * DEG
    env.close()


# --------------------------------------------------------------------------------------
def test_suspension_settles_at_3_deg_with_three_loads_and_4_with_four():
    env = UnloadEnv(load_config(), "paper-sim-1", camera=False)
    obs = env.reset()
    # three 500 kg loads on the bed: 3.0 deg "up" (negative pitch); +-0.2 deg as the issue asks
    assert math.degrees(obs.truth.surface_pitch) == pytest.approx(-3.0, abs=0.2)
    # add ours: take the truck away and set the loaded pallet on the bed at its landing spot
    ph = env.physics
    ph.set_chassis_x(-3.0)
    T_W_S = ph.T_W_surface()
    T_S_P = se3.translation(env.scene.layout.landing_x_W - T_W_S[0, 3], 0.0, env.cfg.pallet.height_m + 0.002)
    ph.place_pallet(T_W_S @ T_S_P)
    for _ in range(int(4.0 / env.control_period)):
        obs = env.step(hold())
    assert obs.truth.touched_down
    assert math.degrees(obs.truth.surface_pitch) == pytest.approx(-4.0, abs=0.2)
    env.close()


@pytest.mark.parametrize("direction, angle", [("up", 4.0), ("down", 2.0), ("up", 0.0)])
def test_pallet_set_down_on_a_slope_settles_at_its_pitch(direction, angle):
    env = UnloadEnv(
        load_config(),
        "paper-truck-3",
        overrides=[f"sim.surface.direction={direction}", f"sim.floor.angle_deg={angle}"],
        camera=False,
    )
    env.reset()
    ph = env.physics
    ph.set_chassis_x(-3.0)
    T_W_S = ph.T_W_surface()
    ph.place_pallet(T_W_S @ se3.translation(0.7, 0.0, env.cfg.pallet.height_m + 0.003))
    for _ in range(int(1.5 / env.control_period)):
        obs = env.step(hold())
    p0 = obs.truth.T_o_pallet[:3, 3].copy()
    for _ in range(int(5.0 / env.control_period)):
        obs = env.step(hold())
    tr = obs.truth
    # flat on the slope to 0.1 deg (the tolerance; contact softness is ~0.2 mm over 1.1 m)
    assert math.degrees(tr.pallet_pitch) == pytest.approx(math.degrees(tr.surface_pitch), abs=0.1)
    assert abs(math.degrees(tr.pallet_roll)) < 0.1
    # and it does not creep down the slope (elliptic cone, impratio 10): < 0.5 mm in 5 s
    assert np.linalg.norm(tr.T_o_pallet[:3, 3] - p0) < 5e-4
    env.close()


def test_scripted_episode_logs_and_drag_metric():
    # lower the empty pallet onto a 2 deg "down" floor with the fork horizontal until the tines
    # hang free in the pockets (0.15 m clearance + 37 mm for the pallet's 2 deg over the tines
    # + 9 mm into the 55 mm - 37 mm free band), then reverse out: nothing touches, nothing drags
    env = UnloadEnv(load_config(), "paper-truck-2", camera=False)
    ctrl = ScriptedController(
        [
            Segment(3.92, lift_velocity=-0.05),
            Segment(3.08),
            Segment(15.0, drive_velocity=-0.1, phase=Phase.WITHDRAWING),
        ]
    )
    log = run_episode(env, ctrl, max_time_s=30.0)
    assert log.withdraw_start_s == pytest.approx(7.0, abs=0.05)
    withdrawing = log.t >= log.withdraw_start_s
    assert np.max(log.truth["tine_pallet_force"][withdrawing]) < 1.0
    assert log.drag_m is not None and log.drag_m < 2e-4
    assert log.final_truth.tip_clearance > 0.3  # 1.5 m of reversing takes the tips out
    assert log.max_penetration_m < 1e-3
    np.testing.assert_allclose(log.state_odometry[-1], log.truth["chassis_x"][-1], atol=0.03)
    # 15 s at 0.1 m/s: 1.5 m of true travel (the drive's lag delays it; the 0.5 s tail
    # takes in the run-out; measured 1.494 m)
    assert log.truck_travel_m == pytest.approx(0.1 * 15.0, abs=0.01)
    env.close()


def test_limit_switch_feels_only_the_top_of_the_tines():
    # lower the fork through a pallet set down on a level floor until the tines rest on the
    # bottom boards: the heel then bears from below, which a switch under the top deck must not
    # feel (MuJoCo's touch sensor re-projects contacts along their normals; make sure it does
    # not pick up the bottom face)
    env = UnloadEnv(load_config(), "flat-carton", camera=False)
    obs = env.reset()
    for _ in range(int(8.0 / env.control_period)):
        obs = env.step(lower(-0.05))
    tr = obs.truth
    assert tr.touched_down and tr.heel_force > 500.0, tr  # the 300 kg fork rests on the bottom boards
    assert abs(tr.lift_force) < 1.0  # chain slack
    assert not tr.limit_switch and tr.switch_force < 1.0
    env.close()


def test_a_leaning_carton_leans_on_its_pallet_as_configured():
    """``sim.load.carton.lean_*``: the carton, hinged at its near bottom edge, leans back by
    lean_deg over lean_duration_s from lean_start_s, the pallet under it unmoved by it
    (the truck holds still)."""
    env = UnloadEnv(load_config(), "tall-carton-lean", camera=False)
    env.reset()
    ph = env.physics

    def lean():  # the carton's pitch relative to the pallet (positive: its far end down)
        return se3.pitch(se3.invert(ph.T_W_body("pallet")) @ ph.T_W_body("carton"))

    pitches = {}
    while env.t < 4.6:
        obs = env.step(ForkCommand.hold(0.0, Phase.LOWERING))
        for t in (1.9, 3.0, 4.5):
            if abs(obs.t - t) < 1e-6 or (t not in pitches and obs.t > t):
                pitches.setdefault(t, math.degrees(lean()))
    assert abs(pitches[1.9]) < 0.1  # before the ramp: upright (its servo's sag only)
    assert pitches[3.0] == pytest.approx(-0.5, abs=0.1)  # halfway
    assert pitches[4.5] == pytest.approx(-1.0, abs=0.1)  # leaned back 1 deg: its far end up
    env.close()
