"""The tracker on several sensors (issue 14, part 2): a mast camera and a chassis camera.

Tall loads (a 1.0 x 1.0 m box of 1.2-1.8 m) on issue 14's descent (the fork lowers 0.2 m
and tilts to -3 deg while the pallet pivots on its far edge to -2.8 deg), simulator-like
noise, rendered for every sensor by the synthetic ray caster; the surface is a bed whose
near edge is flush with the pallet's near face, so the chassis camera sees the pallet's
front from below it. The loads ride their pallet rigidly: what is measured is the fit of
pallet and load, so the trackers here accept tall loads without the load check
(``tall_load=None``; by default they would not start, tests/test_track_load_check.py).
"""

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from palletrack.config import load_config
from palletrack.kinematics import make_kinematics, make_sensors
from palletrack.synthetic import DepthNoise, make_synthetic_camera, make_synthetic_sensor, pallet_model, sensor_clouds, tall_load_descent
from palletrack.tracking import MalformedInput, MultiSensorTracker, SensorFrame, TrackerNotStarted, make_multi_tracker, tracker_kwargs

PRESETS = Path(__file__).resolve().parents[1] / "src" / "palletrack" / "configs"
#: the mast camera, and on the chassis right of the pallet in front of the mast, looking up at
#: the pallet's front, a depth camera (configs/two-sensors.yaml) and a 32-beam LiDAR (mast-lidar.yaml)
MAST, CHASSIS = yaml.safe_load((PRESETS / "two-sensors.yaml").read_text())["sensors"]
LIDAR = yaml.safe_load((PRESETS / "mast-lidar.yaml").read_text())["sensors"][1]
TOL_DEG, TOL_M = 0.10, 0.003  # the tracker's tolerances at simulator noise (docs/tracker.md: sigma 5 mm)


@pytest.fixture(scope="module")
def rig():
    cfg = load_config(overrides={"sensors": [MAST, CHASSIS]})
    return cfg, make_kinematics(cfg), make_sensors(cfg)


def _descent(rig, load_height, start_height, n=8):
    cfg, kin, sensors = rig
    p = cfg.pallet
    noise = DepthNoise.like_simulator(cfg)
    model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="box", load_size=(1.0, 1.0, load_height))
    frames = list(tall_load_descent(kin, make_synthetic_camera(cfg, noise, seed=1), model, p.height_m, start_height, n, "pivot"))
    casters = {s.name: make_synthetic_sensor(s, noise, seed=k + 3) for k, s in enumerate(sensors)}
    return frames, sensor_clouds(kin, sensors, casters, model, frames)


def _run(rig, frames, clouds, names, drop=None):
    cfg, kin, sensors = rig
    order = [s for n in names for s in sensors if s.name == n] + [s for s in sensors if s.name not in names]
    tracker = MultiSensorTracker(kin, order, **{**tracker_kwargs(cfg), "tall_load": None})
    tracker.start_frames([SensorFrame(n, clouds[0][n], frames[0].state) for n in names])
    out = []
    for k in range(1, len(frames)):
        use = [n for n in names if not (drop and drop(k, n))]
        e = tracker.update_frames([SensorFrame(n, clouds[k][n], frames[k].state) for n in use])
        out.append((e, frames[k].truth))
    return out


def _errors(results):
    return [
        (abs(math.degrees(e.relative_tilt - t.relative_tilt)), abs(e.height_offset - t.height_offset)) for e, t in results if e.valid
    ]


def test_default_config_gives_one_sensor_the_mast_camera():
    cfg = load_config()
    tracker = make_multi_tracker(cfg)
    assert [s.name for s in tracker.sensors] == ["camera"]
    np.testing.assert_allclose(tracker.kinematics.T_o_rgbd(_state()), make_kinematics(cfg).T_o_rgbd(_state()), atol=1e-12)
    with pytest.raises(TrackerNotStarted):
        tracker.update(np.zeros((10, 3)), _state())


def _state():
    from palletrack.kinematics import ForkState

    return ForkState(reach=0.1, fork_height=1.0, tilt=0.02, limit_switch=True)


@pytest.mark.parametrize("load_height, start_height", [(1.8, 1.2)])
def test_two_sensors_track_a_tall_load_within_tolerance_and_survive_a_dropout(rig, load_height, start_height):
    frames, clouds = _descent(rig, load_height, start_height)
    both = _run(rig, frames, clouds, ["mast", "chassis"])
    assert all(e.valid for e, _ in both), [e.reason for e, _ in both if not e.valid]
    assert all(e.sensors == ("mast", "chassis") and e.missing is None for e, _ in both)
    worst = np.max(_errors(both), axis=0)
    assert worst[0] < TOL_DEG and worst[1] < TOL_M, worst
    # the chassis camera drops out every other frame: tracking goes on, the estimate says what is missing
    gappy = _run(rig, frames, clouds, ["mast", "chassis"], drop=lambda k, n: n == "chassis" and k % 2 == 0)
    for k, (e, _) in enumerate(gappy, start=1):
        assert e.valid, e.reason
        assert (e.missing is not None) == (k % 2 == 0)
        if e.missing:
            assert "no frame from chassis" in e.missing and e.sensors == ("mast",)
    worst = np.max(_errors(gappy), axis=0)
    assert worst[0] < TOL_DEG and worst[1] < TOL_M, worst


@pytest.mark.slow
@pytest.mark.parametrize("load_height", [1.2, 1.5, 1.8])
@pytest.mark.parametrize("start_height", [0.3, 0.8, 1.4])
def test_tall_loads_over_the_lift_range_no_valid_estimate_off_by_more_than_a_quarter_degree(rig, load_height, start_height):
    frames, clouds = _descent(rig, load_height, start_height)
    for names in (["mast"], ["mast", "chassis"]):
        results = _run(rig, frames, clouds, names)
        errors = _errors(results)
        assert all(err < 0.25 for err, _ in errors), (names, errors)
        # the load rides the pallet rigidly here: the load check never fails
        assert not any("load: " in (e.reason or "") for e, _ in results), [e.reason for e, _ in results]
        if len(names) == 2:  # with the second sensor: valid and within the tracker's tolerances
            assert len(errors) == len(results), [e.reason for e, _ in results if not e.valid]
            worst = np.max(errors, axis=0)
            assert worst[0] < TOL_DEG and worst[1] < TOL_M, worst


def test_frames_from_unknown_or_repeated_sensors_are_refused(rig):
    cfg, kin, sensors = rig
    tracker = MultiSensorTracker(kin, sensors, **tracker_kwargs(cfg))
    cloud = np.full((4, 3), np.nan, dtype=np.float32)
    with pytest.raises(MalformedInput, match="unknown sensor 'side'"):
        tracker.start_frames([SensorFrame("side", cloud, _state())])
    with pytest.raises(MalformedInput, match="two frames from sensor 'mast'"):
        tracker.start_frames([SensorFrame("mast", cloud, _state()), SensorFrame("mast", cloud, _state())])
    with pytest.raises(MalformedInput, match="no frames"):
        tracker.start_frames([])


def test_the_sensors_points_reach_the_registration_mixed_not_one_sensor_first(rig):
    """The registration's coarse stage takes the first ``coarse_num_points`` of a cloud as a
    random sample: with the sensors' points in sensor order it was the mast camera's alone
    (the pallet layer slid 3-6 deg off in the simulator once the pallet rested)."""
    cfg, kin, sensors = rig
    tracker = MultiSensorTracker(kin, sensors, **tracker_kwargs(cfg))
    mast, other = np.zeros((2000, 3)), np.ones((1000, 3))
    cloud = tracker._shuffled([mast, other])
    assert cloud.shape == (3000, 3)
    head = cloud[:1500, 0]  # what the coarse stage sees
    assert 0.25 < head.mean() < 0.42  # a third of them the second sensor's, not none


#: a 32-beam spinning LiDAR (45 deg vertical field, 0.35 deg steps, 1 cm range noise) on the chassis


def test_mast_camera_and_chassis_lidar_within_tolerance_lidar_alone_never_wrong():
    from palletrack.synthetic import LidarNoise

    cfg = load_config(overrides={"sensors": [MAST, LIDAR]})
    kin, sensors = make_kinematics(cfg), make_sensors(cfg)
    p = cfg.pallet
    noise = DepthNoise.like_simulator(cfg)
    model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="box", load_size=(1.0, 1.0, 1.8))
    frames = list(tall_load_descent(kin, make_synthetic_camera(cfg, noise, seed=1), model, p.height_m, 0.3, 6, "pivot"))
    casters = {"mast": make_synthetic_sensor(sensors[0], noise, seed=3), "lidar": make_synthetic_sensor(sensors[1], LidarNoise(0.01), seed=4)}
    clouds = sensor_clouds(kin, sensors, casters, model, frames)
    assert clouds[0]["lidar"].ndim == 2 and clouds[0]["lidar"].shape[0] > 1000
    rig = (cfg, kin, sensors)
    both = _run(rig, frames, clouds, ["mast", "lidar"])
    assert all(e.valid for e, _ in both), [e.reason for e, _ in both if not e.valid]
    worst = np.max(_errors(both), axis=0)
    assert worst[0] < TOL_DEG and worst[1] < TOL_M, worst
    alone = _run(rig, frames, clouds, ["lidar"])  # sparse and noisy: it says invalid rather than guess
    assert all(err < 0.25 for err, _ in _errors(alone)), _errors(alone)


def test_the_multi_sensor_tracker_measures_the_placement_on_the_reference_image(rig):
    """The pallet 8 cm further out, 2 cm left, turned 2 deg (the simulator's
    ``pallet_offset_m`` / ``pallet_yaw_deg``): measured on the mast camera's start image as
    the single-camera tracker does; a start without the reference sensor's image keeps the
    configured placement and says why."""
    from palletrack.kinematics import ForkState, se3
    from palletrack.synthetic import ground_plane, render_sensors

    cfg, kin, sensors = rig
    p = cfg.pallet
    state = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)
    true = se3.translation(0.08, 0.02, 0.0) @ kin.T_fork_pallet @ se3.rot_z(math.radians(2.0))
    model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="carton")
    casters = {s.name: make_synthetic_sensor(s, DepthNoise.like_simulator(cfg), seed=k + 3) for k, s in enumerate(sensors)}
    clouds = render_sensors(casters, sensors, kin, state, model, kin.T_o_fork(state) @ true, [ground_plane()])
    tracker = MultiSensorTracker(kin, list(sensors), **tracker_kwargs(cfg))
    found = tracker.start_frames([SensorFrame(n, clouds[n], state) for n in ("mast", "chassis")])
    assert found.measured and found is tracker.placement, found.reason
    assert abs(found.dx - 0.08) < 0.01 and abs(found.dy - 0.02) < 0.01 and abs(math.degrees(found.yaw) - 2.0) < 0.5
    alone = MultiSensorTracker(kin, list(sensors), **tracker_kwargs(cfg)).start_frames([SensorFrame("chassis", clouds["chassis"], state)])
    assert not alone.measured and "reference sensor 'mast'" in alone.reason
