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
