"""Faults the simulator injects (``sim.faults``): each one's effect on the sensor stream.

Open loop (scripted commands, no controller): what the controller would be given under
each fault, against the simulator's truth. Calibration faults build the world with the
error while the config the controller gets keeps the nominal value.
"""

import math

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.control import ForkCommand, Phase
from palletrack.kinematics import make_kinematics, se3
from palletrack.sim import UnloadEnv

HOLD = ForkCommand.hold(0.0, Phase.LOWERING)
REVERSE = ForkCommand(lift_velocity=0.0, tilt_reference=0.0, drive_velocity=-0.2, phase=Phase.WITHDRAWING)
QUIET_ODOMETRY = ["sim.sensors.odometry_noise_fraction=0", "sim.sensors.odometry_slip_fraction=0"]


def run(overrides, seconds, command=HOLD, camera=False, scenario="flat-carton"):
    """(env, first observation, observations of ``seconds`` of ``command``); the env is closed."""
    env = UnloadEnv(load_config(), scenario, overrides=overrides, camera=camera, camera_backend="raycast")
    first = env.reset()
    steps = [env.step(command) for _ in range(int(round(seconds / env.control_period)))]
    env.close()
    return env, first, steps


# --- truck state ---------------------------------------------------------------------------
def travel(first, obs):
    """True chassis travel since the episode's start (the chassis may creep ~0.2 um while settling)."""
    return np.array([o.truth.chassis_x - first.truth.chassis_x for o in obs])


def test_odometry_freezes_at_its_time():
    _, first, obs = run(QUIET_ODOMETRY + ["sim.faults.odometry_freeze_at_s=1.0"], 2.0, REVERSE)
    before = [o for o in obs if o.t < 1.0 - 1e-9]
    after = [o for o in obs if o.t >= 1.0 - 1e-9]
    # noise and slip off: the odometry is the true travel until the freeze ...
    np.testing.assert_allclose([o.state.odometry for o in before], travel(first, before), atol=1e-9)
    # ... and then stays where it was while the truck goes on reversing
    assert {o.state.odometry for o in after} == {before[-1].state.odometry}
    assert after[-1].truth.chassis_x - before[-1].truth.chassis_x < -0.15


def test_odometry_scale_multiplies_the_reported_travel():
    _, first, obs = run(QUIET_ODOMETRY + ["sim.faults.odometry_scale=1.5"], 1.5, REVERSE)
    assert obs[-1].truth.chassis_x < -0.2
    np.testing.assert_allclose([o.state.odometry for o in obs], 1.5 * travel(first, obs), atol=1e-9)


def test_limit_switch_stuck_off_while_the_pallet_bears_on_it():
    _, first, obs = run(["sim.faults.limit_switch_stuck=off", "sim.faults.limit_switch_stuck_at_s=0.5"], 1.0)
    assert first.state.limit_switch and first.truth.limit_switch
    assert all(o.truth.limit_switch for o in obs)  # the loaded pallet rests on the heel throughout
    assert [o.state.limit_switch for o in obs] == [o.t < 0.5 - 1e-9 for o in obs]


def test_limit_switch_stuck_on_with_nothing_on_the_fork():
    env = UnloadEnv(load_config(), "flat-carton", overrides=["sim.faults.limit_switch_stuck=on"], camera=False)
    env.reset()
    env.physics.place_pallet(se3.translation(4.0, 0.0, 0.5))  # the pallet taken off the fork
    obs = [env.step(HOLD) for _ in range(10)]
    env.close()
    assert not any(o.truth.limit_switch for o in obs) and max(o.truth.switch_force for o in obs) == 0.0
    assert all(o.state.limit_switch for o in obs)


def test_no_truck_state_in_the_dropout_window_and_odometry_counts_on():
    _, first, obs = run(QUIET_ODOMETRY + ["sim.faults.state_dropout_s=[0.4, 0.8]"], 1.2, REVERSE)
    assert [o.state is None for o in obs] == [0.4 - 1e-9 <= o.t < 0.8 - 1e-9 for o in obs]
    # the truck kept counting while its states were lost
    assert obs[-1].state.odometry == pytest.approx(travel(first, obs)[-1], abs=1e-9)


def test_truck_clock_offset_moves_only_the_truck_stamp():
    _, first, obs = run(["sim.faults.state_clock_offset_s=1000"], 0.2)
    for o in [first, *obs]:
        assert o.state.stamp == pytest.approx(o.t, abs=1e-12)  # receive time: the controller's clock
        assert o.state.truck_stamp == pytest.approx(o.t + 1000.0, abs=1e-9)


def test_tilt_sensor_bias_is_added_to_the_reported_tilt():
    _, _, obs = run(["sim.faults.tilt_sensor_bias_deg=0.5"], 2.0)
    err_deg = np.degrees([o.state.tilt - o.truth.tilt for o in obs])
    # 100 samples with 0.02 deg noise: the mean is the bias to ~0.002 deg
    assert np.mean(err_deg) == pytest.approx(0.5, abs=0.01)
    assert np.std(err_deg) == pytest.approx(0.02, rel=0.3)


# --- camera stream -------------------------------------------------------------------------
def frames(obs):
    return [o.frame for o in obs if o.frame is not None]


def test_no_frames_in_the_camera_dropout_window():
    _, first, obs = run(["camera.rate_hz=10", "sim.faults.camera_dropout_s=[0.2, 0.5]"], 0.8, camera=True)
    stamps = [first.frame.stamp] + [f.stamp for f in frames(obs)]
    np.testing.assert_allclose(stamps, [0.0, 0.1, 0.5, 0.6, 0.7, 0.8], atol=1e-9)


def test_a_frozen_camera_repeats_its_image_with_new_stamps():
    _, first, obs = run(["camera.rate_hz=10", "sim.faults.camera_freeze_s=[0.2, 0.5]"], 0.6, camera=True)
    fs = [first.frame] + frames(obs)
    np.testing.assert_allclose([f.stamp for f in fs], np.arange(7) * 0.1, atol=1e-9)
    assert [f.seq for f in fs] == list(range(7))
    last_good = fs[1]  # captured at 0.1
    for f in fs[2:5]:  # 0.2, 0.3, 0.4: the 0.1 image again (noise and dropped pixels included)
        assert np.array_equal(f.points_C, last_good.points_C, equal_nan=True)
    # outside the window every frame is new (fresh noise)
    assert not np.array_equal(fs[5].points_C, last_good.points_C, equal_nan=True)
    assert not np.array_equal(fs[1].points_C, fs[0].points_C, equal_nan=True)


def test_camera_latency_delays_arrival_but_keeps_the_capture_stamp():
    _, first, obs = run(["camera.rate_hz=10", "sim.faults.camera_latency_s=0.25"], 1.0, camera=True)
    assert first.frame is None  # the frame captured at t = 0 is still on its way
    got = [(o.t, o.frame.stamp) for o in obs if o.frame is not None]
    np.testing.assert_allclose([s for _, s in got], np.arange(8) * 0.1, atol=1e-9)  # 0.0 ... 0.7 arrived by 1.0
    # each arrives at the first control step at or after capture + 0.25 s (steps are 20 ms)
    delays = np.array([t - s for t, s in got])
    assert np.all(delays >= 0.25 - 1e-9) and np.all(delays < 0.25 + 0.02)


# --- calibration errors: the world is built with them, the controller's config is nominal ---
def nominal_and_world(overrides):
    env = UnloadEnv(load_config(), "flat-carton", overrides=overrides, camera=False)
    env.reset()
    nominal = make_kinematics(env.cfg)  # what the controller is built from
    st = env.true_state()
    T_sim = env.physics.T_o_rgbd()
    env.close()
    return env, nominal, st, T_sim


def test_camera_pitch_error_turns_the_real_camera():
    env, nominal, st, T_o_C = nominal_and_world(["sim.faults.camera_pitch_error_deg=1.5"])
    assert env.cfg.truck.camera_mount.pitch_down_deg == 60.0  # the controller's config is nominal
    R_err = se3.invert(nominal.T_o_rgbd(st)) @ T_o_C
    assert math.degrees(se3.rotation_angle(R_err)) == pytest.approx(1.5, abs=1e-4)
    # it turned about the camera's x axis (right), looking further down: its optical axis
    # (z of C) points more steeply down in o
    z_nom, z_true = nominal.T_o_rgbd(st)[:3, 2], T_o_C[:3, 2]
    assert math.degrees(math.asin(-z_true[2]) - math.asin(-z_nom[2])) == pytest.approx(1.5, abs=1e-3)
    np.testing.assert_allclose(T_o_C[:3, 3], nominal.T_o_rgbd(st)[:3, 3], atol=1e-6)


def test_camera_position_error_moves_the_real_camera():
    env, nominal, st, T_o_C = nominal_and_world(["sim.faults.camera_xyz_error_m=[0.02, -0.01, 0.03]"])
    assert env.cfg.truck.camera_mount.xyz_m == (0.05, 0.0, 2.2)
    # the inner mast's frame has the axes of o: the offset shows unchanged in o
    np.testing.assert_allclose(T_o_C[:3, 3] - nominal.T_o_rgbd(st)[:3, 3], [0.02, -0.01, 0.03], atol=1e-4)
    assert se3.rotation_angle(se3.invert(nominal.T_o_rgbd(st)) @ T_o_C) < 1e-6


def test_mast_slope_error_changes_how_far_the_camera_rises():
    env, nominal, st, T_o_C = nominal_and_world(["sim.faults.mast_slope_error=0.1"])
    assert env.cfg.truck.mast.slopes == (0.0, 0.5)
    m = nominal.geometry.mast
    assert st.fork_height > m.breakpoint
    # above the breakpoint the inner mast rises 10 % more per metre of fork travel
    expected = 0.1 * m.slopes[1] * (st.fork_height - m.breakpoint)
    assert T_o_C[2, 3] - nominal.T_o_rgbd(st)[2, 3] == pytest.approx(expected, abs=2e-4)


def test_pallet_placed_off_its_configured_spot():
    overrides = ["sim.faults.pallet_offset_m=[0.06, 0.02]", "sim.faults.pallet_yaw_deg=2"]
    env = UnloadEnv(load_config(), "paper-truck-3", overrides=overrides, camera=False)
    obs = env.reset()
    ph = env.physics
    nominal = make_kinematics(env.cfg)
    T_fork_pallet = se3.invert(ph.T_W_site("fork")) @ ph.T_W_body("pallet")
    env.close()
    T_nom = nominal.T_fork_pallet
    # 6 cm further out along the tines, 2 cm to the left, turned 2 deg (settled on the tines:
    # the contacts' softness, < 1 mm)
    np.testing.assert_allclose(T_fork_pallet[:2, 3] - T_nom[:2, 3], [0.06, 0.02], atol=1e-3)
    yaw = math.degrees(math.atan2(T_fork_pallet[1, 0], T_fork_pallet[0, 0]))
    assert yaw == pytest.approx(2.0, abs=0.05)
    # the truth's carry position is the real one: carried, the offset is ~0
    assert abs(obs.truth.height_offset) < 1e-3 and obs.truth.limit_switch


def test_an_empty_pallet_pulled_out_4_cm_does_not_press_the_heel_switch():
    # measured: the switch zone (0.15 m from the heel) then holds only part of the first top
    # board; the empty pallet's 25 kg give 17 N at 4 cm (11 N at 6-10 cm) against 20 N; 34 N
    # at 0-2 cm. A 500 kg carton still presses it (243-346 N).
    def switch_at(scenario, dx):
        env = UnloadEnv(load_config(), scenario, overrides=[f"sim.faults.pallet_offset_m=[{dx}, 0]"], camera=False)
        obs = env.reset()
        env.close()
        return obs.state.limit_switch, obs.truth.switch_force

    threshold = load_config().sim.limit_switch.threshold_n
    on, force = switch_at("paper-truck-1", 0.02)
    assert on and force > threshold
    on, force = switch_at("paper-truck-1", 0.06)
    assert not on and force < threshold
    assert switch_at("paper-truck-3", 0.06)[0]


def test_a_yawed_pallet_needs_room_before_the_backrest():
    from palletrack.config import ConfigError

    with pytest.raises(ConfigError, match="sim.faults.pallet_yaw_deg: turned 3 deg, a near corner"):
        load_config(overrides=["sim.faults.pallet_yaw_deg=3"])
    load_config(overrides=["sim.faults.pallet_yaw_deg=3", "sim.faults.pallet_offset_m=[0.02, 0]"])


def test_without_faults_the_world_is_the_config():
    from palletrack.sim.layout import world_config

    cfg = load_config()
    assert world_config(cfg) is cfg
