"""``sensors:``: the schema, its checks, and every sensor's pose from the truck state."""

import math

import numpy as np
import pytest

from palletrack.config import ConfigError, configured_sensors, load_config
from palletrack.kinematics import ForkState, make_kinematics, make_sensors, se3, sensor_by_name

CHASSIS_CAM = {"name": "chassis", "kind": "depth_camera", "mount": {"link": "o", "xyz_m": [0.9, 0.0, 0.35], "rpy_deg": [0, 5, 0]}}
LIDAR = {
    "name": "lidar",
    "kind": "lidar",
    "mount": {"link": "tilt", "xyz_m": [0.1, 0.3, 0.2], "rpy_deg": [0, 0, 10]},
    "lidar": {"vertical_angles_deg": [-15, -5, 5, 15], "horizontal_resolution_deg": 1.0, "range_m": [0.3, 50], "rate_hz": 10},
}


def _state(h=0.8, tilt_deg=2.0, reach=0.3):
    return ForkState(reach=reach, fork_height=h, tilt=math.radians(tilt_deg), limit_switch=True)


def test_no_sensors_list_means_the_mast_camera():
    cfg = load_config()
    (s,) = configured_sensors(cfg)
    assert (s.name, s.kind, s.mount.link, s.camera) == ("camera", "depth_camera", "inr", cfg.camera)
    (sensor,) = make_sensors(cfg)
    kin = make_kinematics(cfg)
    for state in (_state(), _state(h=2.0, tilt_deg=-4.0, reach=0.0)):
        np.testing.assert_allclose(sensor.T_o_S(kin, state), kin.T_o_rgbd(state), atol=1e-12)
    # a rolled and yawed camera_mount maps onto rpy the same way
    cfg2 = load_config(overrides=["truck.camera_mount.roll_deg=3", "truck.camera_mount.yaw_deg=-7"])
    (sensor2,) = make_sensors(cfg2)
    np.testing.assert_allclose(sensor2.T_o_S(make_kinematics(cfg2), _state()), make_kinematics(cfg2).T_o_rgbd(_state()), atol=1e-12)


def test_sensors_on_each_link_follow_their_link():
    cfg = load_config(overrides={"sensors": [CHASSIS_CAM, LIDAR]})
    kin = make_kinematics(cfg)
    chassis = sensor_by_name(make_sensors(cfg), "chassis")
    lidar = sensor_by_name(make_sensors(cfg), "lidar")
    assert chassis.camera.width == cfg.camera.width_px  # inherits camera: intrinsics
    assert lidar.lidar.ray_directions.shape == (4 * 360, 3) and lidar.rate_hz == 10
    a, b = _state(h=0.5, tilt_deg=0.0), _state(h=1.5, tilt_deg=-4.0, reach=0.1)
    # the chassis camera does not move with the mast, reach or tilt; it looks 5 deg down
    np.testing.assert_allclose(chassis.T_o_S(kin, a), chassis.T_o_S(kin, b))
    z_C = chassis.T_o_S(kin, a)[:3, 2]
    assert z_C == pytest.approx([math.cos(math.radians(5)), 0.0, -math.sin(math.radians(5))], abs=1e-12)
    # the tilt-mounted lidar keeps its pose relative to the tilt link
    for s in (a, b):
        np.testing.assert_allclose(se3.invert(kin.T_o_tilt(s)) @ lidar.T_o_S(kin, s), lidar.T_link_S, atol=1e-12)
    R_ab = lidar.T_o_S(kin, b)[:3, :3] @ lidar.T_o_S(kin, a)[:3, :3].T
    np.testing.assert_allclose(R_ab, se3.rot_y(b.tilt - a.tilt)[:3, :3], atol=1e-12)
    assert np.linalg.norm(lidar.T_o_S(kin, b)[:3, 3] - lidar.T_o_S(kin, a)[:3, 3]) > 0.9  # it rides the fork up 1 m


@pytest.mark.parametrize(
    "sensors, expected",
    [
        ([CHASSIS_CAM, CHASSIS_CAM], "sensors: duplicate sensor name 'chassis'"),
        ([{"name": "x", "kind": "depth_camera", "mount": {"link": "fork", "xyz_m": [0, 0, 0]}}], "unknown link 'fork'"),
        ([{"name": "x", "kind": "lidar", "mount": {"link": "o", "xyz_m": [0, 0, 0]}}], "a lidar needs its beam pattern"),
        ([{"name": "x", "kind": "sonar", "mount": {"link": "o", "xyz_m": [0, 0, 0]}}], "sensors.kind: Input should be"),
    ],
)
def test_bad_sensor_lists_are_refused_with_a_clear_reason(sensors, expected):
    with pytest.raises(ConfigError) as info:
        load_config(overrides={"sensors": sensors})
    assert expected in str(info.value)
