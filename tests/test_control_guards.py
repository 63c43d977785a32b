"""Issue 8 in the pure core: one clock, stamped inputs, tracking off the loop, every phase
guarded. Against the scripted fake truck (no MuJoCo)."""

import math
import threading
import time

import numpy as np
import pytest

from fake_truck import Camera, FakeTracker, FakeWorld, run
from palletrack.control import (
    ControllerParams,
    NoTiltControl,
    Phase,
    ScheduledRunner,
    ThreadedRunner,
    TrackingJob,
    UnloadController,
)
from palletrack.config import load_config
from palletrack.kinematics import ForkState, make_kinematics
from palletrack.tracking import Frame, TrackingEstimate

DEG = math.pi / 180
KIN = make_kinematics(load_config())


def state(t, h=1.1, tilt=0.0, switch=True, odo=0.0, truck_stamp=None):
    return ForkState(reach=0.0, fork_height=h, tilt=tilt, limit_switch=switch, odometry=odo, stamp=t,
                     truck_stamp=truck_stamp)


def make(world, cls=UnloadController, latency=0.0, **params):
    tracker = FakeTracker(world)
    return cls(ControllerParams(**params), KIN, tracker, ScheduledRunner(tracker, latency)), tracker


def stopped_after(r, t_halt, within=0.1):
    """Every command from ``within`` s after ``t_halt`` on commands no motion."""
    later = [c for t, c in zip(r.times, r.commands) if t >= t_halt + within - 1e-9]
    assert later, "the run recorded nothing after the halt"
    return all(c.lift_velocity == 0.0 and c.drive_velocity == 0.0 for c in later)


def halt_time(ctl):
    return next(t for t, e in ctl.events if e.startswith("halted"))


def test_the_tracker_gets_the_fork_state_at_the_frame_stamp_not_the_newest():
    # a frame 100 ms old while the fork tilts at 3 deg/s: the newest state is 0.3 deg off
    world = FakeWorld(0.0)
    ctl, tracker = make(world)
    seen = []
    orig = tracker.update
    tracker.update = lambda points, st, **kw: (seen.append(st), orig(points, st, **kw))[1]
    cam = Camera()
    rate = 3.0 * DEG
    for k in range(30):
        t = 0.02 * k
        frame = cam(t - 0.1) if k >= 5 and k % 5 == 0 else None
        ctl.step(t, state(t, tilt=rate * t), frame)
    assert len(seen) >= 3
    for st in seen:
        assert st.tilt == pytest.approx(rate * st.stamp, abs=1e-9)
        assert abs(st.tilt - rate * (st.stamp + 0.1)) == pytest.approx(0.3 * DEG, rel=1e-6)


# --- one clock, stamped inputs ------------------------------------------------------------------
def test_time_going_backwards_halts():
    ctl, _ = make(FakeWorld(0.0))
    ctl.step(1.0, state(1.0), None)
    cmd = ctl.step(0.9, state(0.9), None)
    assert cmd.phase is Phase.HALTED and "backwards" in ctl.halt_reason and cmd.lift_velocity == 0.0


@pytest.mark.parametrize(
    "stamp_of, reason",
    [
        (lambda t: t + 0.5, "in the future"),
        (lambda t: t - 0.8, "s old"),
        (lambda t: 0.0, "not newer"),  # the same frame replayed
    ],
)
def test_bad_frame_stamps_are_rejected_and_the_watchdog_names_them(stamp_of, reason):
    world = FakeWorld(0.0)
    ctl, tracker = make(world, camera_timeout=0.5, max_frame_age=0.5)
    cam = Camera()
    cmd = None
    for k in range(100):
        t = 0.02 * k
        frame = cam(t if k == 0 else stamp_of(t)) if k % 5 == 0 else None
        cmd = ctl.step(t, world.state(stamp=t), frame)
        if cmd.phase is Phase.HALTED:
            break
        world.advance(cmd, 0.02)
    assert tracker.update_calls == 0  # no rejected frame reached the tracker
    assert cmd.phase is Phase.HALTED and "no usable camera frame" in ctl.halt_reason
    assert reason in ctl.halt_reason
    assert 0.5 < t <= 0.62


def test_a_frozen_camera_is_caught():
    world = FakeWorld(0.0)
    ctl, tracker = make(world, camera_timeout=0.5)
    still = np.array([[0.0, 0.0, 1.0]])
    for k in range(100):
        t = 0.02 * k
        cmd = ctl.step(t, world.state(stamp=t), Frame(still, stamp=t) if k % 5 == 0 else None)
        if cmd.phase is Phase.HALTED:
            break
        world.advance(cmd, 0.02)
    assert cmd.phase is Phase.HALTED and "camera frozen" in ctl.halt_reason


def test_states_from_the_future_or_out_of_order_are_rejected_then_stale():
    ctl, _ = make(FakeWorld(0.0), stale_timeout=0.3)
    ctl.step(0.0, state(0.0), None)
    for k in range(1, 30):
        t = 0.02 * k
        bad = state(t + 1.0) if k % 2 else state(0.0)  # future, or replayed
        cmd = ctl.step(t, bad, None)
        if cmd.phase is Phase.HALTED:
            break
    assert cmd.phase is Phase.HALTED and "stale" in ctl.halt_reason
    assert "future" in str(ctl.events) and "not newer" in str(ctl.events)
    assert 0.3 < t <= 0.34


def test_the_trucks_own_clock_is_never_compared_with_ours():
    # the truck's clock 1000 s ahead: only truck_stamp carries it; nothing goes stale
    world = FakeWorld(surface_pitch=-3.0 * DEG)
    ctl, _ = make(world)
    orig = world.state
    world.state = lambda stamp=None: ForkState(**{**orig(stamp).__dict__, "truck_stamp": (stamp or 0.0) + 1000.0})
    r = run(ctl, world)
    assert r.phases[-1] is Phase.DONE, ctl.events


# --- tracking off the loop ------------------------------------------------------------------
def test_estimates_arrive_after_the_latency_and_the_loop_does_not_wait():
    world = FakeWorld(0.0)
    ctl, tracker = make(world, latency=0.15)
    cam = Camera()
    ctl.step(0.0, state(0.0), cam(0.0))  # start: busy until 0.15
    tracker.override = [TrackingEstimate(valid=True, relative_tilt=1.0 * DEG, relative_roll=0.0, height_offset=0.0,
                                         pallet_tilt_change=0.0)]
    refs = []
    for k in range(1, 30):
        t = 0.02 * k
        cmd = ctl.step(t, state(t), cam(t) if k == 10 else None)
        refs.append((t, cmd.tilt_reference))
    changed = [t for t, ref in refs if ref == pytest.approx(1.0 * DEG)]
    # frame at 0.2, ready at 0.35: used in the first step after that, not before
    assert changed and changed[0] == pytest.approx(0.36)


def test_a_busy_tracker_goes_on_with_the_newest_frame():
    world = FakeWorld(0.0)
    tracker = FakeTracker(world)
    runner = ScheduledRunner(tracker, latency_s=0.4)
    cam = Camera()
    runner.submit(TrackingJob(cam(0.0), state(0.0), "start"), 0.0)
    for t in (0.1, 0.2, 0.3):  # arrive while busy: only the newest survives
        runner.submit(TrackingJob(cam(t), state(t)), t)
    assert runner.poll(0.39) == []
    done = runner.poll(0.4)
    assert [r.job.kind for r in done] == ["start"]
    assert runner.dropped == 2
    nxt = runner.poll(0.8)
    assert len(nxt) == 1 and nxt[0].frame_stamp == pytest.approx(0.3) and nxt[0].ready_at == pytest.approx(0.8)


@pytest.mark.parametrize("latency, max_age", [(0.15, 0.5), (0.4, 0.8)])
def test_closed_loop_with_tracking_latency(latency, max_age):
    world = FakeWorld(surface_pitch=-4.0 * DEG)
    ctl, _ = make(world, latency=latency, max_frame_age=max_age)
    r = run(ctl, world)
    assert r.phases[-1] is Phase.DONE, ctl.events
    assert world.dragged == 0.0
    assert abs(world.tilt - world.surface_pitch) < 0.35 * DEG


def test_estimates_older_than_the_age_limit_are_not_used():
    # 400 ms of compute at 5 Hz: a frame waits up to 200 ms for the tracker, so estimates
    # arrive 0.4-0.6 s after their frame; with the default 0.5 s limit the controller stops
    world = FakeWorld(surface_pitch=-4.0 * DEG)
    ctl, _ = make(world, latency=0.4, max_frame_age=0.5)
    r = run(ctl, world, tail=0.2)
    assert r.phases[-1] is Phase.HALTED and "s old when it arrived" in ctl.halt_reason
    assert stopped_after(r, halt_time(ctl), within=0.0)


def _wait_for(cond, timeout=5.0):
    deadline = time.perf_counter() + timeout
    while not cond():
        assert time.perf_counter() < deadline, "timed out"
        time.sleep(0.002)


def test_a_start_waiting_for_the_tracker_is_never_dropped():
    world = FakeWorld(0.0)
    tracker = FakeTracker(world)
    runner = ScheduledRunner(tracker, latency_s=0.3)
    cam = Camera()
    runner.submit(TrackingJob(cam(0.0), state(0.0), "start"), 0.0)  # runs, busy until 0.3
    runner.submit(TrackingJob(cam(0.1), state(0.1), "start"), 0.1)  # a restart waits ...
    runner.submit(TrackingJob(cam(0.2), state(0.2)), 0.2)  # ... and an update takes its slot as a start
    runner.poll(0.6)
    assert tracker.start_calls == 2 and tracker.update_calls == 0


def test_threaded_runner_does_not_block_the_loop_and_delivers_later():
    world = FakeWorld(0.0)
    release = threading.Event()
    entered = threading.Event()

    class Slow(FakeTracker):
        def update(self, points_C, st, **kw):
            entered.set()
            release.wait(5.0)
            return super().update(points_C, st, **kw)

    tracker = Slow(world)
    runner = ThreadedRunner(tracker)
    try:
        ctl = UnloadController(ControllerParams(), KIN, tracker, runner)
        cam = Camera()
        ctl.step(0.0, state(0.0), cam(0.0))
        _wait_for(lambda: tracker.start_calls == 1)
        ctl.step(0.02, state(0.02), cam(0.02))  # goes to the worker, which gets stuck in it
        assert entered.wait(5.0)
        t0 = time.perf_counter()
        for k in range(2, 12):
            cmd = ctl.step(0.02 * k, state(0.02 * k), None)
            assert cmd.phase is Phase.LOWERING and ctl.last_info.estimate is None
        assert time.perf_counter() - t0 < 0.5  # the loop went on while the tracker was stuck
        release.set()
        deadline, k, got = time.perf_counter() + 5.0, 12, None
        while got is None and time.perf_counter() < deadline:
            time.sleep(0.005)
            ctl.step(0.02 * k, state(0.02 * k), None)
            got, k = ctl.last_info.estimate, k + 1
        assert got is not None and got.valid
        assert ctl.last_info.estimate_stamps == [pytest.approx(0.02)]
    finally:
        runner.close()


def test_threaded_runner_reraises_a_tracker_bug_in_the_control_thread():
    class Buggy(FakeTracker):
        def update(self, points_C, st, **kw):
            raise ZeroDivisionError("bug")

    tracker = Buggy(FakeWorld(0.0))
    runner = ThreadedRunner(tracker)
    try:
        cam = Camera()
        runner.submit(TrackingJob(cam(0.0), state(0.0), "start"), 0.0)
        _wait_for(lambda: tracker.start_calls == 1)
        runner.submit(TrackingJob(cam(0.1), state(0.1)), 0.1)
        deadline = time.perf_counter() + 5.0
        with pytest.raises(RuntimeError, match="tracking thread failed"):
            while time.perf_counter() < deadline:
                runner.poll(0.2)
                time.sleep(0.01)
    finally:
        runner.close()


# --- the limit switch ------------------------------------------------------------------
def test_switch_chatter_shorter_than_the_debounce_is_ignored():
    ctl, _ = make(FakeWorld(0.0), switch_debounce=0.1, release_extra_descent=0.0)
    h = 1.0
    for k in range(40):
        t = 0.02 * k
        chatter = k in (10, 11, 12, 20, 21)  # 40-60 ms drop-outs
        cmd = ctl.step(t, state(t, h=h, switch=not chatter), None)
        assert cmd.phase is Phase.LOWERING
        h -= 0.001
    for k in range(40, 60):  # a real release: counts after 100 ms
        t = 0.02 * k
        cmd = ctl.step(t, state(t, h=h, switch=False), None)
        if cmd.phase is not Phase.LOWERING:
            break
        h -= 0.001
    assert t == pytest.approx(0.8 + 0.1)


# --- aligning ------------------------------------------------------------------------------
def test_aligning_has_its_own_timeout():
    ctl, tracker = make(FakeWorld(0.0), align_timeout=2.0, release_extra_descent=0.0, witness_timeout=100.0,
                        switch_debounce=0.0)
    cam = Camera()
    ctl.step(0.0, state(0.0, h=1.0), cam(0.0))
    for k in range(1, 200):
        t = 0.02 * k
        tracker.override = [TrackingEstimate(valid=True, relative_tilt=0.6 * DEG, relative_roll=0.0,
                                             height_offset=0.02, pallet_tilt_change=0.0)]
        # the tilt never follows its reference (a stuck valve)
        cmd = ctl.step(t, state(t, h=0.99, switch=False), cam(t) if k % 10 == 0 else None)
        if cmd.phase is Phase.HALTED:
            break
    assert "could not align within 2.0 s" in ctl.halt_reason and "0.60 deg" in ctl.halt_reason
    assert t == pytest.approx(0.02 + 2.0, abs=0.03)


# --- withdrawal -------------------------------------------------------------------------------
def _fault_at_withdrawal(ctl, action):
    def on_step(t, world):
        if ctl.phase is Phase.WITHDRAWING and not getattr(on_step, "done", False):
            action(world)
            on_step.done = True
    return on_step


@pytest.mark.parametrize("surface_deg", [-4.0, 2.0])
def test_frozen_odometry_stops_the_truck_within_the_bound(surface_deg):
    world = FakeWorld(surface_pitch=surface_deg * DEG)
    ctl, _ = make(world)
    r = run(ctl, world, tail=0.5, on_step=_fault_at_withdrawal(ctl, lambda w: setattr(w, "odometry_frozen", True)))
    assert r.phases[-1] is Phase.HALTED, ctl.events
    assert "frozen" in ctl.halt_reason
    t_h = halt_time(ctl)
    assert stopped_after(r, t_h)
    assert -world.chassis < 0.1  # it noticed within a few centimetres of travel
    assert world.dragged == 0.0


@pytest.mark.parametrize("surface_deg", [-4.0, 2.0])
def test_over_reporting_odometry_no_longer_passes(surface_deg):
    world = FakeWorld(surface_pitch=surface_deg * DEG, odometry_scale=1.5)
    ctl, _ = make(world)
    r = run(ctl, world, tail=0.5)
    assert r.phases[-1] is Phase.HALTED, ctl.events
    # the pallet check (two estimates past 4 mm) or the odometry speed check, whichever first
    assert "over-reports" in ctl.halt_reason or "faster than the drive" in ctl.halt_reason
    assert stopped_after(r, halt_time(ctl))
    assert -world.chassis < 0.05


def test_a_pallet_following_the_fork_stops_the_truck_within_a_frame_of_the_threshold():
    world = FakeWorld(surface_pitch=-4.0 * DEG)
    ctl, _ = make(world)
    r = run(ctl, world, tail=0.5, camera_every=1,  # 50 Hz: drag at 0.1 m/s moves 2 mm a frame
            on_step=_fault_at_withdrawal(ctl, lambda w: setattr(w, "stuck_to_fork", True)))
    assert r.phases[-1] is Phase.HALTED and "drag starting" in ctl.halt_reason, ctl.events
    assert stopped_after(r, halt_time(ctl))
    # counted from the anchor (no zero): two frames past the threshold halt, the second
    # one frame's travel (2 mm) after the first
    frame = ctl.params.withdraw_speed * 0.02
    assert world.dragged <= ctl.params.withdraw_drag_halt + 2 * frame + 1e-9


def test_withdrawal_time_is_bounded_without_a_camera():
    # the baseline (no tracking) with odometry advancing at a tenth of the truth: only the
    # time bound is left
    world = FakeWorld(surface_pitch=0.0, odometry_scale=0.1)
    ctl, _ = make(world, cls=NoTiltControl, odometry_stall_timeout=100.0)
    r = run(ctl, world, tail=0.5)
    assert r.phases[-1] is Phase.HALTED and "bound" in ctl.halt_reason, ctl.events
    wd = ctl.mem.withdrawal
    assert -world.chassis <= ctl.params.withdraw_speed * wd.time_bound + 0.01
    assert stopped_after(r, halt_time(ctl))


def test_odometry_faster_than_the_drive_halts():
    world = FakeWorld(surface_pitch=0.0, odometry_scale=2.0)
    ctl, _ = make(world, cls=NoTiltControl)
    r = run(ctl, world, tail=0.5)
    assert r.phases[-1] is Phase.HALTED and "faster than the drive" in ctl.halt_reason, ctl.events
    assert stopped_after(r, halt_time(ctl))


def test_an_outside_halt_stops_for_good():
    ctl, _ = make(FakeWorld(0.0))
    ctl.step(0.0, state(0.0), None)
    cmd = ctl.halt(0.02, "truck reports ESTOP")
    assert cmd.phase is Phase.HALTED and cmd.lift_velocity == 0.0 and cmd.drive_velocity == 0.0
    assert ctl.step(0.04, state(0.04), None).phase is Phase.HALTED and ctl.halt_reason == "truck reports ESTOP"
