"""The closed loop on several sensors (issue 14): the simulator delivers every configured
sensor's frames, the controller pairs each with the fork state at its own stamp, and a
tall load goes down without drag with a mast camera and a chassis camera."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from palletrack.config import load_config
from palletrack.control import ControllerParams, ForkCommand, Phase, UnloadController
from palletrack.kinematics import ForkState, make_kinematics
from palletrack.sim import UnloadEnv
from palletrack.tracking import Frame

#: the preset: the mast camera and a chassis camera looking up at the pallet's front (docs/tracker.md)
TWO_SENSORS = Path(__file__).resolve().parents[1] / "src" / "palletrack" / "configs" / "two-sensors.yaml"
MAST_LIDAR = TWO_SENSORS.with_name("mast-lidar.yaml")
MAST_GUARD = TWO_SENSORS.with_name("mast-guard.yaml")
MAST, CHASSIS = yaml.safe_load(TWO_SENSORS.read_text())["sensors"]
SMALL = {"width_px": 64, "height_px": 48, "hfov_deg": 75, "vfov_deg": 65, "depth_range_m": [0.3, 6.0]}


def _frames(overrides, seconds=0.5):
    """(main frame's sensor and stamp, the others' sensors and stamps) per step that delivered one."""
    cfg = load_config(overrides=overrides)
    out = []
    with UnloadEnv(cfg, camera_backend="raycast") as env:
        obs = env.reset()
        while True:
            if obs.frame is not None:
                f = obs.frame
                assert f.points_C.ndim == 3 and f.points_C.shape[-1] == 3
                out.append(((f.sensor, round(f.stamp, 3)), [(o.sensor, round(o.stamp, 3)) for o in f.others]))
            if obs.t >= seconds - 1e-9:
                return out
            obs = env.step(ForkCommand.hold(0.0, Phase.LOWERING))


def test_env_delivers_every_sensor_at_its_own_rate_and_the_mast_dropout_silences_the_mast_alone():
    sensors = [{**MAST, "camera": {**SMALL, "rate_hz": 10}}, {**CHASSIS, "camera": {**SMALL, "rate_hz": 5}}]
    base = {"sensors": sensors, "sim.load.kind": "none", "camera.rate_hz": 10}
    got = _frames(base)
    # one frame per mast frame, the chassis camera's newest beside it (its own stamp) until its next is due
    assert got == [(("mast", t), [("chassis", round(0.2 * (round(t * 10) // 2), 3))]) for t in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)]
    # the mast camera drops out in [0.15, 0.35]: the chassis camera's frame at 0.2 comes alone (the
    # mast's last, at 0.1, is a whole period old: its next one was due), nothing arrives at 0.3
    dropped = _frames({**base, "sim.faults.camera_dropout_s": [0.15, 0.35]})
    assert dropped == [(("mast", 0.0), [("chassis", 0.0)]), (("mast", 0.1), [("chassis", 0.0)]), (("chassis", 0.2), []),
                       (("mast", 0.4), [("chassis", 0.4)]), (("mast", 0.5), [("chassis", 0.4)])]


def test_env_freezes_the_mast_camera_alone_with_several_sensors():
    """``camera_freeze_s`` on the reference sensor (``sim.faults.sensors.<name>`` does the
    others): its frames in the window repeat the last cloud before it, new stamps; the
    chassis camera's stay fresh."""
    sensors = [{**MAST, "camera": {**SMALL, "rate_hz": 10}}, {**CHASSIS, "camera": {**SMALL, "rate_hz": 10}}]
    cfg = load_config(overrides={"sensors": sensors, "sim.load.kind": "none", "camera.rate_hz": 10,
                                 "sim.faults.camera_freeze_s": [0.15, 0.35]})
    clouds = {}
    with UnloadEnv(cfg, camera_backend="raycast") as env:
        obs = env.reset()
        while obs.t < 0.5 - 1e-9:
            if obs.frame is not None:
                for f in (obs.frame, *obs.frame.others):
                    clouds[(f.sensor, round(f.stamp, 3))] = f.points_C
            obs = env.step(ForkCommand(lift_velocity=-0.3, tilt_reference=0.0, drive_velocity=0.0, phase=Phase.LOWERING))
    same = lambda a, b: np.array_equal(a, b, equal_nan=True)  # noqa: E731
    assert same(clouds[("mast", 0.2)], clouds[("mast", 0.1)]) and same(clouds[("mast", 0.3)], clouds[("mast", 0.1)])
    assert not same(clouds[("mast", 0.4)], clouds[("mast", 0.1)])
    assert not same(clouds[("chassis", 0.2)], clouds[("chassis", 0.1)])


class _Jobs:
    """A tracking runner that keeps the jobs it is given (what the controller submits)."""

    dropped = 0

    def __init__(self):
        self.jobs = []

    def submit(self, job, now):
        self.jobs.append(job)

    def poll(self, now):
        return []

    def close(self):
        pass


def test_controller_pairs_each_sensor_frame_with_the_fork_state_at_its_own_stamp():
    kin = make_kinematics(load_config())
    runner = _Jobs()
    ctl = UnloadController(ControllerParams(switch_debounce=0.0), kin, None, runner)

    def state(t):  # the fork lowers at 0.1 m/s and tilts at -1 deg/s
        return ForkState(reach=0.0, fork_height=1.1 - 0.1 * t, tilt=math.radians(-1.0) * t, limit_switch=True, odometry=0.0)

    pts = np.zeros((4, 3))
    for k in range(3):
        ctl.step(0.02 * k, state(0.02 * k), None)
    others = (Frame(pts, 0.01, "chassis", 0), Frame(pts, 0.005, "lidar", 0), Frame(pts, -1.0, "old", 0))
    ctl.step(0.06, state(0.06), Frame(pts, 0.04, "mast", 0, others))
    (job,) = runner.jobs
    assert job.kind == "start" and job.frame.sensor == "mast"
    assert job.state.fork_height == pytest.approx(1.1 - 0.004)
    # each other frame with the state at its own stamp; one older than the history is left out (and counted)
    assert [f.sensor for f in job.others] == ["chassis", "lidar"]
    for f, t in zip(job.others, (0.01, 0.005)):
        assert f.stamp == t and f.state.fork_height == pytest.approx(1.1 - 0.1 * t)
        assert f.state.tilt == pytest.approx(math.radians(-1.0) * t)
    assert ctl.mem.rejections.get("old frame") == 1
    assert [f.sensor for f in job.sensor_frames()] == ["mast", "chassis", "lidar"]


def test_a_frozen_or_stale_other_sensor_is_left_out_and_a_frame_riding_along_again_is_not():
    """Another sensor's frames are judged on their own stream: one that repeats its previous
    cloud with a new stamp (a frozen camera) is left out, and so is that frame when it rides
    along with the next main frame; a good frame riding along again is used again."""
    kin = make_kinematics(load_config())
    runner = _Jobs()
    ctl = UnloadController(ControllerParams(switch_debounce=0.0), kin, None, runner)
    state = ForkState(reach=0.0, fork_height=1.0, tilt=0.0, limit_switch=True, odometry=0.0)
    rng = np.random.default_rng(0)
    mast = lambda: rng.normal(size=(4, 3))  # noqa: E731 - fresh noise: never frozen
    guard = rng.normal(size=(4, 3))
    t = 0.0
    for k in range(3):
        ctl.step(t, replace(state, stamp=t), None)
        t += 0.02
    sent = [(0.04, (Frame(guard, 0.04, "guard", 0),)),  # used
            (0.08, (Frame(guard, 0.04, "guard", 0),)),  # the same frame riding along: used again
            (0.12, (Frame(guard.copy(), 0.12, "guard", 1),)),  # a new stamp, the same cloud: frozen
            (0.16, (Frame(guard.copy(), 0.12, "guard", 1),))]  # the frozen frame riding along
    for stamp, others in sent:
        while t < stamp + 0.02 - 1e-9:
            ctl.step(t, replace(state, stamp=t), None)
            t += 0.02
        ctl.step(t, replace(state, stamp=t), Frame(mast(), stamp, "mast", 0, others))
        t += 0.02
    assert [[o.sensor for o in j.others] for j in runner.jobs] == [["guard"], ["guard"], [], []]
    assert ctl.mem.rejections.get("guard frame") == 2
    assert any("guard frame identical to its previous one (sensor frozen)" in e for _, e in ctl.events)


@pytest.mark.slow
@pytest.mark.parametrize("name, config, second", [
    ("tall-carton-1.8", TWO_SENSORS, "chassis"), ("tall-carton-1.5", MAST_LIDAR, "lidar"), ("tall-carton-1.2", MAST_GUARD, "guard"),
])
def test_tall_load_with_mast_and_a_chassis_sensor_unloads_without_drag(name, config, second):
    """A rigid tall load. The chassis depth camera and the LiDAR at the pallet's front cannot
    build the load check on it (a lean would go unseen: the test below), so by default they
    do not start; let start, they unload it on the fit of pallet and load."""
    from palletrack.experiments.runner import run_scenario

    accept = [] if second == "guard" else ["tracker.load_check_required_above_m=null"]
    r = run_scenario(load_config(config), name, extra_overrides=accept)
    rec = r.record
    # physics truth, not the controller's claim
    assert rec.outcome == "completed", rec.outcome_reason
    assert rec.drag_mm <= 5.0
    est = r.estimates
    made = [k for k, v in enumerate(est.valid) if np.isfinite(v)]
    assert len(made) > 20
    # the estimates came from both sensors, and the valid ones are within the tracker's tolerance of the truth
    assert sum(set(est.sensors[k]) == {"mast", second} for k in made) >= 0.9 * len(made)
    assert np.mean(est.valid[made]) >= 0.9
    assert rec.tilt_error_rms_deg is not None and rec.tilt_error_rms_deg < 0.1
    # the load rides the pallet: with the camera high at the pallet's side (it sees the deck's side
    # strip at every height) nearly every estimate is checked while the pallet is carried (the
    # check does not run once it rests: withdrawal), far from the load check's 0.2 deg limit
    if second == "guard":
        t_withdraw = next(t for t, e in rec.events if e == "withdrawing")
        carried = [k for k in made if est.frame_stamp[k] < t_withdraw]
        assert len(carried) > 15 and rec.load_check_judged >= 0.9 * len(carried) and rec.max_load_shift_deg < 0.2
        assert rec.load_check_wait_s == 0.0  # the check was never unable to judge


@pytest.mark.slow
def test_tall_load_with_a_miscalibrated_chassis_camera_unloads_without_drag():
    """The chassis camera's true mount 10 mm further forward and pitched 1 deg more than
    configured (``sim.faults.sensors.chassis``): its points disagree with the mast
    camera's a little more as the fork moves. Measured (this commit): completed, drag
    0.03 mm, tilt error RMS 0.12 deg (under 0.1 deg with it exact: the test above)."""
    from palletrack.experiments.runner import run_scenario

    r = run_scenario(load_config(TWO_SENSORS), "tall-carton-1.8", extra_overrides=[
        'sim.faults.sensors={"chassis": {"rpy_error_deg": [0, 1.0, 0], "xyz_error_m": [0.01, 0, 0]}}',
        "tracker.load_check_required_above_m=null"])
    rec = r.record
    assert rec.drag_mm <= 5.0
    assert rec.outcome == "completed", rec.outcome_reason
    assert abs(rec.final_true_relative_tilt_deg) <= 0.25


@pytest.mark.slow
def test_tall_load_keeps_tracking_when_the_mast_camera_drops_out():
    from palletrack.experiments.runner import run_scenario

    r = run_scenario(load_config(TWO_SENSORS), "tall-carton-1.5",
                     extra_overrides=["sim.faults.camera_dropout_s=[2.0, 2.6]", "tracker.load_check_required_above_m=null"])
    rec = r.record
    assert rec.drag_mm <= 5.0
    assert rec.outcome == "completed" or (rec.outcome == "halted" and rec.halt_reason)
    est = r.estimates
    # estimates of frames stamped in the outage (ready sim.tracker_latency_s = 0.03 s after their frame)
    during = [k for k, t in enumerate(est.t) if 2.0 < t < 2.6 and np.isfinite(est.valid[k])]
    assert len(during) >= 2, "no estimates during the mast camera's outage"
    for k in during:
        assert est.sensors[k] == ("chassis",) and "no frame from mast" in est.missing[k]
    # before it, both sensors
    before = [k for k in range(during[0]) if np.isfinite(est.valid[k])]
    assert est.sensors[before[-1]] == ("mast", "chassis")


@pytest.mark.slow
def test_a_carton_leaning_on_its_pallet_is_unloaded_on_the_pallets_own_surfaces_with_the_guard_camera():
    """tall-carton-lean: the 1.5 m carton leans back 1 deg on its pallet while the fork
    lowers (physics: a hinged body on a servo). Outcomes from the simulator's truth."""
    from palletrack.experiments.runner import run_scenario

    guard = run_scenario(load_config(MAST_GUARD), "tall-carton-lean").record
    # the guard camera sees the deck beside the load: once the joint fit leans off it, the
    # estimates are fits of the pallet's own surfaces, within the tracker's 0.1 deg
    assert guard.outcome == "completed" and guard.drag_mm < 1.0, (guard.outcome, guard.halt_reason)
    assert abs(guard.final_true_relative_tilt_deg) <= 0.25
    assert guard.max_tilt_error_deg < 0.10 and guard.pallet_surface_estimates >= 30 and guard.invalid_estimates == 0
    assert any("the load moved on its pallet" in e for _, e in guard.events)
    # the mast camera alone cannot see the lean, so by default it does not start on a load this tall
    alone = run_scenario(load_config(), "tall-carton-lean").record
    assert alone.outcome == "halted" and "load_check_required_above_m" in alone.halt_reason and alone.drag_mm < 0.5
    # let start, its estimates follow the load, and it finishes with the fork about 1 deg off
    # the pallet while its estimate says parallel; so does the chassis camera at the pallet's front
    for config in (None, TWO_SENSORS):
        r = run_scenario(load_config(config), "tall-carton-lean", extra_overrides=["tracker.load_check_required_above_m=null"]).record
        assert abs(r.final_true_relative_tilt_deg) > 0.5 and abs(r.final_estimated_relative_tilt_deg) < 0.25, config
        assert r.max_tilt_error_deg > 0.5
