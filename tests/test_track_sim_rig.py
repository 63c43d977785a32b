"""Every configured sensor in the simulator: where its site sits, and what it sees."""

import math

import mujoco
import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.kinematics import make_sensors, se3, sensor_by_name
from palletrack.sim import Physics
from palletrack.sim.model import build_scene
from palletrack.sim.rig import make_sensor_rig

SENSORS = [
    {"name": "chassis", "kind": "depth_camera", "mount": {"link": "o", "xyz_m": [0.45, -0.75, 0.40], "rpy_deg": [0, -25, 46]},
     "camera": {"width_px": 64, "height_px": 48, "hfov_deg": 75, "vfov_deg": 65, "depth_range_m": [0.3, 6.0], "rate_hz": 10}},
    {"name": "lidar", "kind": "lidar", "mount": {"link": "tilt", "xyz_m": [0.0, 0.6, 0.5], "rpy_deg": [0, 0, 0]},
     "lidar": {"vertical_angles_deg": [-30, -20, -10, 0, 10], "horizontal_resolution_deg": 2.0, "range_m": [0.2, 30],
               "noise_sigma_m": 0.0, "rate_hz": 10}},
]


@pytest.fixture(scope="module")
def sim():
    cfg = load_config(overrides={"sensors": SENSORS, "sim.load.kind": "none", "camera.rate_hz": 10})
    scene = build_scene(cfg)
    ph = Physics(scene)
    ph.reset()
    mujoco.mj_forward(ph.model, ph.data)
    rig = make_sensor_rig(cfg, ph.model, ph.data, backend="raycast")
    yield cfg, scene, ph, rig
    rig.close()


def _set_joints(ph, lift, tilt):
    d, q = ph.data, ph._qadr
    d.qpos[q["lift"]] = lift
    d.qpos[q["inner_mast"]] = ph.kin.mast_height(lift)
    d.qpos[q["tilt"]] = tilt
    mujoco.mj_kinematics(ph.model, d)


def test_each_sensor_sits_where_the_kinematics_put_it_on_its_link(sim):
    cfg, scene, ph, rig = sim
    sensors = make_sensors(cfg)
    for lift, tilt in ((0.6, 0.0), (1.4, math.radians(-4.0))):
        _set_joints(ph, lift, tilt)
        T_W_o = ph.T_W_o()
        for name in ("chassis", "lidar"):
            expected = T_W_o @ sensor_by_name(sensors, name).T_o_S(ph.kin, ph.true_state())
            np.testing.assert_allclose(rig.devices[name].T_W_C() if name == "chassis" else rig.devices[name].T_W_S(),
                                       expected, atol=1e-6)


def test_the_lidar_and_the_chassis_camera_see_the_ground_where_it_is(sim):
    cfg, scene, ph, rig = sim
    _set_joints(ph, 0.8, 0.0)
    lidar = rig.devices["lidar"]
    cloud = rig.cloud("lidar", None)
    assert cloud.ndim == 2 and cloud.shape[1] == 3 and 0 < cloud.shape[0] <= 5 * 180
    world = se3.transform_points(lidar.T_W_S(), cloud.astype(np.float64))
    # beams that go down from 0.5 m + the carriage's height land on the ground (z = 0) or on the pallet (above it)
    assert np.all(world[:, 2] > -1e-4)
    r = np.linalg.norm(cloud, axis=1)
    assert r.min() >= 0.2 and r.max() <= 30.0
    # the noisy lidar: the same beams, ranges off by its sigma
    noisy = type(lidar)(ph.model, ph.data, lidar.pattern, "sensor_lidar", noise_sigma_m=0.02)
    b = np.linalg.norm(noisy.cloud(np.random.default_rng(0)), axis=1)
    assert b.shape == r.shape and np.std(b - r) == pytest.approx(0.02, abs=0.004)
    # the chassis camera looks up at the carried pallet: most of what it sees is the pallet
    cam = rig.devices["chassis"]
    pts = rig.cloud("chassis", None).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    in_pallet = se3.transform_points(se3.invert(ph.T_W_body("pallet")) @ cam.T_W_C(), pts.astype(np.float64))
    p = cfg.pallet
    on = (np.abs(in_pallet[:, 0]) <= p.length_m / 2 + 1e-3) & (np.abs(in_pallet[:, 1]) <= p.width_m / 2 + 1e-3)
    on &= (in_pallet[:, 2] >= -p.height_m - 1e-3) & (in_pallet[:, 2] <= 1e-3)
    assert pts.shape[0] > 100 and on.mean() > 0.5


def test_rig_captures_each_sensor_at_its_own_rate(sim):
    cfg, scene, ph, rig = sim
    stamps = {"chassis": [], "lidar": []}
    for k in range(31):  # 0.3 s at 100 Hz
        for f in rig.capture(k * 0.01, None):
            stamps[f.sensor].append(round(f.stamp, 3))
    assert stamps["chassis"] == stamps["lidar"] == [0.0, 0.1, 0.2, 0.3]


def test_no_sensors_list_no_rig():
    cfg = load_config(overrides=["sim.load.kind=none", "camera.rate_hz=10"])
    scene = build_scene(cfg)
    assert "sensor_" not in scene.xml
    assert make_sensor_rig(cfg, scene.model, mujoco.MjData(scene.model)).sensors == ()


def test_a_sensors_mount_error_moves_the_sensor_the_kinematics_do_not_know_it(sim):
    """``sim.faults.sensors.<name>``: the world's chassis camera sits 20 mm higher and looks
    1 deg further down than configured; the controller's kinematics keep the nominal pose."""
    cfg, *_ = sim
    bad = load_config(overrides={"sensors": SENSORS, "sim.load.kind": "none", "camera.rate_hz": 10,
                                 "sim.faults.sensors": {"chassis": {"xyz_error_m": [0, 0, 0.02], "rpy_error_deg": [0, 1.0, 0]}}})
    scene = build_scene(bad)
    ph = Physics(scene)
    ph.reset()
    mujoco.mj_forward(ph.model, ph.data)
    rig = make_sensor_rig(bad, ph.model, ph.data, backend="raycast")
    try:
        nominal = ph.T_W_o() @ sensor_by_name(make_sensors(bad), "chassis").T_o_S(ph.kin, ph.true_state())
        built = rig.devices["chassis"].T_W_C()
        # the optical frame's z is the body's x; positive pitch looks down
        dz = built[2, 3] - nominal[2, 3]
        down = math.degrees(math.asin(-built[2, 2]) - math.asin(-nominal[2, 2]))
        assert dz == pytest.approx(0.02, abs=1e-6) and down == pytest.approx(1.0, abs=1e-3)
        np.testing.assert_allclose(rig.devices["lidar"].T_W_S(),
                                   ph.T_W_o() @ sensor_by_name(make_sensors(bad), "lidar").T_o_S(ph.kin, ph.true_state()),
                                   atol=1e-9)
    finally:
        rig.close()


def test_per_sensor_dropout_and_freeze_reach_only_their_sensor(sim):
    from palletrack.sim.rig import RigFeed

    cfg, scene, ph, _ = sim
    faults = load_config(overrides={"sensors": SENSORS, "sim.faults.sensors": {
        "lidar": {"dropout_s": [0.1, 0.25]}, "chassis": {"freeze_s": [0.15, 0.3]}}}).sim.faults
    rig = make_sensor_rig(cfg, ph.model, ph.data, backend="raycast")  # its own schedule from t = 0
    feed = RigFeed(rig, faults)
    got = {"chassis": [], "lidar": []}
    for k in range(41):  # 0.4 s at 100 Hz; both sensors at 10 Hz
        t = k * 0.01
        _set_joints(ph, 0.6 + 0.5 * t, 0.0)  # the fork moves: a fresh cloud differs
        feed.capture(t)
        f = feed.arrived(t)
        for fr in ([f, *f.others] if f is not None else []):
            got[fr.sensor].append((round(fr.stamp, 2), fr.points_C))
    assert [s for s, _ in got["lidar"]] == [0.0, 0.3, 0.4]  # 0.1 and 0.2 dropped
    stamps = [s for s, _ in got["chassis"]]
    assert stamps == [0.0, 0.1, 0.2, 0.3, 0.4]
    clouds = dict(got["chassis"])
    np.testing.assert_array_equal(clouds[0.2], clouds[0.1])  # frozen: the last cloud before the window
    assert not np.array_equal(clouds[0.3], clouds[0.1], equal_nan=True)
    rig.close()


def test_a_fault_for_a_sensor_that_is_not_configured_is_refused():
    from palletrack.config import ConfigError

    with pytest.raises(ConfigError, match="sim.faults.sensors.side: no such sensor"):
        load_config(overrides={"sensors": SENSORS, "sim.faults.sensors": {"side": {"dropout_s": [0, 1]}}})
