"""Several sensors on the truck path (``palletrack run`` / ``truck-sim`` with ``sensors:``):
the topics, what is refused, how frames that arrive on their own become one bundle per
instant, and the tracking process taking every sensor's frame. No MuJoCo, no zenoh."""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from palletrack.config import ConfigError, load_config
from palletrack.config.sensors import sensor_topics
from palletrack.deploy.errors import SetupError
from palletrack.deploy.sensor_sources import BundledSources, check_sensor_sources
from palletrack.tracking.frame import Frame, FrameBundler

from test_track_multi import PRESETS

GUARD_PRESET = PRESETS / "mast-guard.yaml"
MAST, GUARD = yaml.safe_load(GUARD_PRESET.read_text())["sensors"]
LIDAR = yaml.safe_load((PRESETS / "mast-lidar.yaml").read_text())["sensors"][1]


def _frame(sensor: str, stamp: float) -> Frame:
    return Frame(np.zeros((2, 2, 3), np.float32), stamp, sensor)


def _seen(bundle: Frame | None):
    return None if bundle is None else (bundle.sensor, bundle.stamp, [(o.sensor, o.stamp) for o in bundle.others])


# --- topics and refusals ----------------------------------------------------------------------
def test_each_sensor_has_its_own_topic_the_first_the_links():
    cfg = load_config(GUARD_PRESET)
    assert sensor_topics(cfg) == {"mast": ("/camera/depth/image_raw", "/camera/depth/camera_info"),
                                  "guard": ("/guard/depth/image_raw", "/guard/depth/camera_info")}
    cfg = load_config(overrides={"sensors": [MAST, {**GUARD, "topic": "/side/depth/image_rect"}]})
    assert sensor_topics(cfg)["guard"] == ("/side/depth/image_rect", "/side/depth/camera_info")
    # the single camera: the link's topics, as before
    assert sensor_topics(load_config()) == {"camera": ("/camera/depth/image_raw", "/camera/depth/camera_info")}


def test_two_sensors_on_one_topic_are_refused():
    with pytest.raises(ConfigError, match="two sensors on topic '/x/depth/image_raw'"):
        load_config(overrides={"sensors": [{**MAST, "topic": "/x/depth/image_raw"}, {**GUARD, "topic": "/x/depth/image_raw"}]})
    # a listed topic that lands on another sensor's default
    cfg = load_config(overrides={"sensors": [MAST, {**GUARD, "topic": "/camera/depth/image_raw"}]})
    with pytest.raises(SetupError, match="'mast' and 'guard' both on topic '/camera/depth/image_raw'"):
        check_sensor_sources(cfg, "zenoh")


def test_what_the_truck_path_cannot_take_is_refused_with_every_reason():
    cfg = load_config(overrides={"sensors": [MAST, LIDAR]})
    with pytest.raises(SetupError) as exc:
        check_sensor_sources(cfg, "azure-kinect")
    text = str(exc.value)
    assert "--camera azure-kinect" in text and "a LiDAR cannot come over the link" in text
    with pytest.raises(SetupError, match="use --camera zenoh"):
        check_sensor_sources(load_config(GUARD_PRESET), "zenoh:/front/depth/image_raw")
    check_sensor_sources(load_config(GUARD_PRESET), "zenoh")  # the preset is fine


def test_truck_sim_refuses_a_lidar_and_faults_it_would_not_apply():
    from palletrack.deploy.sim_camera import make_publishers
    from palletrack.deploy.truck_sim import _check_faults

    env = SimpleNamespace(cfg=load_config(overrides={"sensors": [MAST, LIDAR]}))
    with pytest.raises(ValueError, match="cannot publish a LiDAR"):
        make_publishers(env, None, "16UC1", None)
    cfg = load_config(GUARD_PRESET, overrides={"sim.faults.sensors": {"guard": {"dropout_s": [1.0, 2.0]}}})
    with pytest.raises(ConfigError, match=r"sim.faults.sensors.\{guard\}.dropout_s/freeze_s: truck-sim does not apply"):
        _check_faults(cfg)
    # a mount error is in the scene: truck-sim takes it
    _check_faults(load_config(GUARD_PRESET, overrides={"sim.faults.sensors": {"guard": {"rpy_error_deg": [0, 1, 0]}}}))


# --- bundling ---------------------------------------------------------------------------------
def test_the_bundler_keeps_a_frame_no_newer_than_the_last_for_the_next_bundle():
    b = FrameBundler({"mast": 0.2, "guard": 0.2}, hold=1.5)
    assert _seen(b.add([_frame("mast", 0.0)])) == ("mast", 0.0, [])
    assert b.add([_frame("guard", 0.0)]) is None  # its partner went already: not a frame of its own
    assert _seen(b.add([_frame("mast", 0.2)])) == ("mast", 0.2, [("guard", 0.0)])
    with pytest.raises(ValueError, match="sensor 'lidar', not one of mast, guard"):
        b.add([_frame("lidar", 0.3)])


class _Source:
    """A live source whose frames arrive when the test says."""

    def __init__(self):
        self.queue: list[Frame] = []
        self.intrinsics = None
        self.name = "fake"

    def latest(self):
        return self.queue.pop(0) if self.queue else None

    def stats(self):
        return {}

    def close(self):
        pass


def _play(arrivals, configured_hz=30.0, until=1.3):
    """Step a bundle of a mast and a guard source every 20 ms; ``arrivals``: (arrival time,
    sensor, stamp). Returns [(time handed over, bundle)] and the bundle source."""
    now = [0.0]
    src = {"mast": _Source(), "guard": _Source()}
    b = BundledSources(src, {n: 1.0 / configured_hz for n in src}, lambda: now[0])
    out = []
    for k in range(int(round(until / 0.02)) + 1):
        now[0] = t = round(0.02 * k, 2)
        for a, name, stamp in arrivals:
            if abs(a - t) < 1e-9:
                src[name].queue.append(_frame(name, stamp))
        got = b.latest()
        if got is not None:
            out.append((t, _seen(got)))
    return out, b


def test_frames_of_one_instant_arriving_apart_become_one_bundle():
    # 5 Hz cameras (configured at 30 Hz: the period is measured), the guard's frames 20 ms after
    # the mast's or before them; nothing is handed over before both have spoken
    arrivals = [(0.06, "guard", 0.0), (0.08, "mast", 0.0), (0.26, "guard", 0.2), (0.28, "mast", 0.2),
                (0.46, "mast", 0.4), (0.48, "guard", 0.4), (0.66, "mast", 0.6), (0.68, "guard", 0.6)]
    out, b = _play(arrivals)
    assert out == [(0.08, ("mast", 0.0, [("guard", 0.0)])), (0.28, ("mast", 0.2, [("guard", 0.2)])),
                   (0.48, ("mast", 0.4, [("guard", 0.4)])), (0.68, ("mast", 0.6, [("guard", 0.6)]))]
    assert b.period("guard") == pytest.approx(0.2) and b.incomplete == 0


def test_a_sensor_that_stops_is_waited_for_half_a_period_then_dropped_after_one_and_a_half():
    arrivals = [(0.06, "mast", 0.0), (0.08, "guard", 0.0), (0.26, "mast", 0.2), (0.28, "guard", 0.2),
                (0.46, "mast", 0.4), (0.66, "mast", 0.6), (0.86, "mast", 0.8)]
    out, b = _play(arrivals)
    assert [bundle for _, bundle in out[2:]] == [
        ("mast", 0.4, [("guard", 0.2)]),  # the guard's last still rides along
        ("mast", 0.6, []),  # 0.4 s old: more than 1.5 of its periods
        ("mast", 0.8, []),
    ]
    # each waited half a period (100 ms, to the next 20 ms step) after it arrived
    assert all(0.1 - 1e-9 <= t - a <= 0.12 + 1e-9 for (t, _), a in zip(out[2:], (0.46, 0.66, 0.86)))
    assert b.incomplete == 3


# --- the tracking process ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def guard_descent():
    from palletrack.kinematics import make_kinematics, make_sensors
    from palletrack.synthetic import DepthNoise, make_synthetic_camera, make_synthetic_sensor, pallet_model, sensor_clouds
    from palletrack.synthetic import tall_load_descent

    cfg = load_config(GUARD_PRESET)
    kin, sensors = make_kinematics(cfg), make_sensors(cfg)
    p = cfg.pallet
    noise = DepthNoise.like_simulator(cfg)
    model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="box", load_size=(1.0, 1.0, 1.2))
    frames = list(tall_load_descent(kin, make_synthetic_camera(cfg, noise, seed=1), model, p.height_m, 0.8, 4, "pivot"))
    casters = {s.name: make_synthetic_sensor(s, noise, seed=k + 3) for k, s in enumerate(sensors)}
    return cfg, frames, sensor_clouds(kin, sensors, casters, model, frames)


def test_the_tracking_process_takes_every_sensors_frame_as_the_loops_own_process_does(guard_descent):
    from palletrack.control import ScheduledRunner
    from palletrack.control.tracking_runner import TrackingJob
    from palletrack.deploy.tracking_process import ProcessRunner
    from palletrack.tracking import SensorFrame, make_multi_tracker

    cfg, frames, clouds = guard_descent
    jobs = []
    for k, f in enumerate(frames):
        main = Frame(clouds[k]["mast"].astype(np.float32), f.state.stamp, "mast", k)
        guard = SensorFrame("guard", clouds[k]["guard"].astype(np.float32), f.state, f.state.stamp)
        jobs.append(TrackingJob(main, f.state, "start" if k == 0 else "update", others=(guard,)))
    local = ScheduledRunner(make_multi_tracker(cfg), latency_s=0.0)
    runner = ProcessRunner(cfg)
    got = []
    try:
        for k, job in enumerate(jobs):  # one at a time: nothing is superseded
            runner.submit(job, time.monotonic())
            t_end = time.monotonic() + 60
            while len(got) <= k and time.monotonic() < t_end:
                got += runner.poll(time.monotonic())
                time.sleep(0.01)
            local.submit(job, 0.0)
        want = local.poll(1.0)
    finally:
        runner.close()
    assert len(got) == len(want) == len(frames) and got[0].error is None
    # the start's event line says whether the load check runs this descent
    assert "load check on: the pallet's own surfaces pin its pitch to" in got[0].started.describe()
    for g, w in zip(got[1:], want[1:]):
        assert g.estimate.sensors == ("mast", "guard") and g.estimate.missing is None
        assert g.estimate.valid and math.isfinite(g.estimate.load_shift)  # the guard's view judged the load
        assert g.estimate.relative_tilt == w.estimate.relative_tilt  # bit for bit
        assert g.estimate.load_shift == w.estimate.load_shift


def test_a_faster_camera_does_not_wait_for_a_slower_one_between_its_frames():
    # the mast at 10 Hz, the guard at 5 Hz (both measured from their stamps): the mast frames
    # between two guard frames go at once, with the guard's last riding along
    arrivals = [(0.02, "mast", 0.0), (0.04, "guard", 0.0), (0.12, "mast", 0.1), (0.22, "mast", 0.2), (0.24, "guard", 0.2),
                (0.32, "mast", 0.3), (0.42, "mast", 0.4), (0.44, "guard", 0.4), (0.52, "mast", 0.5)]
    out, _ = _play(arrivals, until=0.6)
    assert out == [(0.04, ("mast", 0.0, [("guard", 0.0)])),
                   # the guard's period not measured yet (one frame): the configured 30 Hz, so it
                   # is waited for (16 ms) and its frame is too old to ride along
                   (0.14, ("mast", 0.1, [])),
                   (0.24, ("mast", 0.2, [("guard", 0.2)])),
                   (0.32, ("mast", 0.3, [("guard", 0.2)])),  # at once: no guard frame is due at 0.3
                   (0.44, ("mast", 0.4, [("guard", 0.4)])),  # waited 20 ms for the guard's of 0.4
                   (0.52, ("mast", 0.5, [("guard", 0.4)]))]
