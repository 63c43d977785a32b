import math
import subprocess
import sys

import pytest

from palletrack.config import ConfigError, config_to_yaml, load_config


def test_defaults_are_reach_truck_kinect_jis_t11():
    cfg = load_config()
    assert (cfg.camera.width_px, cfg.camera.height_px) == (640, 576)
    assert (cfg.camera.hfov_deg, cfg.camera.vfov_deg) == (75.0, 65.0)
    assert tuple(cfg.camera.depth_range_m) == (0.5, 3.86)
    assert (cfg.pallet.length_m, cfg.pallet.width_m, cfg.pallet.height_m) == (1.1, 1.1, 0.144)
    assert cfg.pallet.fork_opening_m == 0.1
    assert cfg.truck.tines.length_m == pytest.approx(1.07)
    assert cfg.truck.tines.thickness_m == pytest.approx(0.045)
    assert cfg.tracker.num_points == 7000
    # degrees at the edge, radians inside
    assert cfg.truck.tilt_range[0] == pytest.approx(math.radians(cfg.truck.tilt_range_deg[0]))
    assert cfg.controller.tilt_threshold == pytest.approx(math.radians(0.25))


@pytest.mark.parametrize(
    "override, expected",
    [
        ("truck.tilt_range_deg=[5, -5]", "truck.tilt_range_deg: lower bound must be < upper bound"),
        ("truck.bogus=1", "truck.bogus: unknown key"),
        ("camera.rate_hz=60", "camera.rate_hz:"),
        ("camera.width_px=-3", "camera.width_px:"),
        ("pallet.height_m=0.2", "pallet.height_m:"),
        ("tracker.min_points=8000", "tracker.min_points:"),
        ("truck.mast.slopes=[0.0, 1.5]", "truck.mast.slopes:"),
        ("truck.tines.thickness_m=0.12", "truck.tines.thickness_m: tines must be thinner"),
        ("controller.tilt_threshold_deg=.nan", "controller.tilt_threshold_deg:"),
        # every float is finite, in plain fields, tuples and optional fields alike
        ("truck.heel_x_m=.nan", "truck.heel_x_m: must be a finite number, not nan"),
        ("truck.camera_mount.xyz_m=[0, .inf, 2]", "truck.camera_mount.xyz_m: must be a finite number, not inf"),
        ("sim.tracker_latency_s=-.inf", "sim.tracker_latency_s: must be a finite number"),
        ("sim.faults.camera_dropout_s=[1, .nan]", "sim.faults.camera_dropout_s: must be a finite number"),
        # settings that contradict each other
        ("controller.lower_speed_m_s=0.0015", "controller.lower_speed_m_s: 0.0015 m/s must exceed sim.lift.deadband_m_s"),
        ("controller.camera_timeout_s=0.06", "controller.camera_timeout_s: 0.06 s must exceed two camera periods"),
        ("controller.withdraw_speed_m_s=1.5", "controller.withdraw_speed_m_s: 1.5 m/s exceeds sim.drive.max_speed_m_s"),
        ("controller.max_frame_age_s=0.03", "controller.max_frame_age_s: 0.03 s must exceed one camera period"),
        ("controller.state_history_s=0.2", "controller.state_history_s:"),
        ("controller.withdraw_time_factor=0.9", "controller.withdraw_time_factor:"),
        ("controller.limit_switch_debounce_s=-0.1", "controller.limit_switch_debounce_s:"),
        ("camera.rate_hz=7", "camera.rate_hz: period 142.9 ms is not a whole number of physics steps"),
        ("sim.control_hz=7", "sim.control_hz: period"),
        # fault windows
        ("sim.faults.camera_freeze_s=[5, 3]", "sim.faults.camera_freeze_s: window [5, 3] ends before it starts"),
        ("sim.faults.state_dropout_s=[-1, 3]", "sim.faults.state_dropout_s: window [-1, 3] starts before the run"),
        ("sim.faults.camera_dropout_s=[10, 130]", "sim.faults.camera_dropout_s: window [10, 130] ends after controller.timeout_s"),
        ("sim.faults.odometry_freeze_at_s=200", "sim.faults.odometry_freeze_at_s: 200 s is after controller.timeout_s"),
        ("sim.faults.limit_switch_stuck=maybe", "sim.faults.limit_switch_stuck:"),
        ("sim.faults.pallet_offset_m=[-0.05, 0]", "sim.faults.pallet_offset_m: dx = -0.05 m pushes the pallet into the backrest"),
        ("sim.faults.pallet_offset_m=[0, 0.2]", "sim.faults.pallet_offset_m: dy = 0.2 m puts a tine outside its pocket"),
        ("sim.faults.mast_slope_error=0.6", "sim.faults.mast_slope_error:"),
        # the simulator's scene, checked when the file is loaded (no simulator needed)
        ("sim.pallet_model.stringer_width_m=0.4", "sim.pallet_model.stringer_width_m: the tines"),
        ("sim.initial.tilt_deg=9", "sim.initial.tilt_deg: 9.0 outside truck.tilt_range_deg"),
    ],
)
def test_errors_name_their_key(override, expected):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=[override])
    assert expected in str(err.value)
    assert "Traceback" not in str(err.value)


def test_each_problem_is_one_line():
    with pytest.raises(ConfigError) as err:
        load_config(overrides=["truck.heel_x_m=.nan", "sim.faults.camera_dropout_s=[5, 3]"])
    assert str(err.value).splitlines() == [
        "invalid configuration:",
        "  truck.heel_x_m: must be a finite number, not nan",
        "  sim.faults.camera_dropout_s: window [5, 3] ends before it starts",
    ]


def test_nan_on_the_command_line_is_a_one_line_error_not_a_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "palletrack.cli", "config", "--set", "truck.heel_x_m=.nan"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        "palletrack: invalid configuration:",
        "  truck.heel_x_m: must be a finite number, not nan",
    ]


def test_every_fault_is_off_by_default(cfg):
    f = cfg.sim.faults
    assert f.odometry_freeze_at_s is None and f.odometry_scale == 1.0
    assert f.limit_switch_stuck is None and f.limit_switch_stuck_at_s == 0.0
    assert f.camera_dropout_s is None and f.camera_freeze_s is None and f.camera_latency_s == 0.0
    assert f.state_dropout_s is None and f.state_clock_offset_s == 0.0 and f.tilt_sensor_bias_deg == 0.0
    assert f.camera_pitch_error_deg == 0.0 and f.camera_xyz_error_m == (0.0, 0.0, 0.0)
    assert f.mast_slope_error == 0.0 and f.pallet_offset_m == (0.0, 0.0) and f.pallet_yaw_deg == 0.0


@pytest.mark.parametrize("value, expected", [("on", "on"), ("off", "off"), ("'on'", "on"), ("null", None)])
def test_limit_switch_stuck_takes_bare_yaml_on_off(value, expected):
    # YAML 1.1 reads a bare on/off as a boolean
    cfg = load_config(overrides=[f"sim.faults.limit_switch_stuck={value}"])
    assert cfg.sim.faults.limit_switch_stuck == expected


def test_true_mast_slope_must_not_outrun_the_fork():
    with pytest.raises(ConfigError, match=r"sim.faults.mast_slope_error: the true inner-mast slopes \[0.0, 1.08"):
        load_config(overrides=["truck.mast.slopes=[0, 0.9]", "sim.faults.mast_slope_error=0.2"])


def test_fault_windows_may_be_empty_but_not_reversed():
    cfg = load_config(overrides=["sim.faults.camera_dropout_s=[4, 4]", "sim.faults.state_dropout_s=[0, 120]"])
    assert cfg.sim.faults.camera_dropout_s == (4.0, 4.0)
    assert cfg.sim.faults.state_dropout_s == (0.0, 120.0)


def test_several_errors_reported_at_once():
    with pytest.raises(ConfigError) as err:
        load_config(overrides={"truck.bogus": 1, "camera.hfov_deg": 0})
    assert len(err.value.problems) == 2


def test_file_layers_on_defaults(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("controller:\n  tilt_threshold_deg: 0.4\n")
    cfg = load_config(f)
    assert cfg.controller.tilt_threshold_deg == 0.4
    assert cfg.camera.width_px == 640  # untouched defaults remain
    cfg2 = load_config(f, ["controller.tilt_threshold_deg=0.3"])
    assert cfg2.controller.tilt_threshold_deg == 0.3  # overrides win over the file


def test_round_trip_through_yaml(tmp_path):
    cfg = load_config(overrides=["pallet.mass_kg=30"])
    f = tmp_path / "effective.yaml"
    f.write_text(config_to_yaml(cfg))
    assert load_config(f) == cfg


@pytest.mark.parametrize(
    "text, expected",
    [("truck: [1, 2\n", "not valid YAML"), ("- a\n- b\n", "top level must be a mapping")],
)
def test_bad_files(tmp_path, text, expected):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=expected):
        load_config(f)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")


def test_malformed_override():
    with pytest.raises(ConfigError, match="key.path=value"):
        load_config(overrides=["truck.tilt_range_deg"])
    with pytest.raises(ConfigError, match="truck.heel_x_m: is a value"):
        load_config(overrides=["truck.heel_x_m.deeper=1"])
