"""The unloading controller against a scripted fake truck (no MuJoCo)."""

import math

import numpy as np
import pytest

from fake_truck import Camera, FakeTracker, FakeWorld, run
from palletrack.config import load_config
from palletrack.control import ControllerParams, ForkCommand, NoTiltControl, Phase, ScheduledRunner, UnloadController
from palletrack.kinematics import ForkState, make_kinematics
from palletrack.tracking import Frame, TrackingEstimate

DEG = math.pi / 180
KIN = make_kinematics(load_config())
THRESHOLD = 0.25 * DEG


def make(world, cls=UnloadController, latency=0.0, **params):
    """A controller on the fake tracker; estimates ready ``latency`` s after their frame
    (0: in the step that delivers the frame). The limit switch counts at once unless a
    test asks for debouncing."""
    params.setdefault("switch_debounce", 0.0)
    tracker = FakeTracker(world)
    return cls(ControllerParams(**params), KIN, tracker, ScheduledRunner(tracker, latency)), tracker


def est(rel_deg=0.0, valid=True, roll_deg=0.0, height=0.0, reason=None):
    return TrackingEstimate(
        valid=valid,
        reason=reason,
        relative_tilt=rel_deg * DEG,
        relative_roll=roll_deg * DEG,
        height_offset=height,
        pallet_tilt_change=0.0,
    )


CAM = Camera()  # CAM(t): a new frame stamped t


def state(h=1.1, tilt=0.0, switch=True, odo=0.0, stamp=None):
    return ForkState(reach=0.0, fork_height=h, tilt=tilt, limit_switch=switch, odometry=odo, stamp=stamp)


# --- the threshold rule ---------------------------------------------------------------
@pytest.mark.parametrize("rel_deg, expect_change", [(0.2, False), (-0.24, False), (0.3, True), (-1.5, True)])
def test_tilt_reference_moves_only_beyond_threshold(rel_deg, expect_change):
    ctl, tracker = make(FakeWorld(0.0))
    ctl.step(0.0, state(tilt=1.0 * DEG), CAM(0.0))  # starts tracking
    tracker.override = [est(rel_deg)]
    cmd = ctl.step(0.02, state(tilt=1.0 * DEG), CAM(0.02))
    assert cmd.phase is Phase.LOWERING
    assert cmd.lift_velocity < 0
    if expect_change:
        # the paper's rule: measured tilt + relative tilt (not the previous reference + ...)
        assert cmd.tilt_reference == pytest.approx(1.0 * DEG + rel_deg * DEG)
    else:
        assert cmd.tilt_reference == pytest.approx(1.0 * DEG)


def test_tilt_reference_is_clipped_to_the_tilt_range_when_just_past_it():
    lo = KIN.geometry.tilt_range[0]
    ctl, tracker = make(FakeWorld(0.0))
    ctl.step(0.0, state(tilt=lo + 0.5 * DEG), CAM(0.0))
    tracker.override = [est(-0.6)]  # needs lo - 0.1 deg: within the threshold of the stop
    cmd = ctl.step(0.02, state(tilt=lo + 0.5 * DEG), CAM(0.02))
    assert cmd.phase is Phase.LOWERING
    assert cmd.tilt_reference == pytest.approx(lo)


def test_a_surface_beyond_the_tilt_range_halts_at_once_saying_how_much():
    ctl, tracker = make(FakeWorld(0.0))
    ctl.step(0.0, state(tilt=-5.0 * DEG), CAM(0.0))
    tracker.override = [est(-2.5)]
    cmd = ctl.step(0.02, state(tilt=-5.0 * DEG), CAM(0.02))
    assert cmd.phase is Phase.HALTED and cmd.lift_velocity == 0.0
    assert "needs a fork tilt of -7.50 deg" in ctl.halt_reason and "range" in ctl.halt_reason


def test_alternating_mode_holds_the_lift_while_the_tilt_moves():
    ctl, tracker = make(FakeWorld(0.0), alternate_tilt_and_height=True)
    ctl.step(0.0, state(), CAM(0.0))
    tracker.override = [est(1.0)]
    cmd = ctl.step(0.02, state(tilt=0.0), CAM(0.02))
    assert cmd.lift_velocity == 0.0  # tilt 1 deg away from its reference: hold the height
    cmd = ctl.step(0.04, state(tilt=0.95 * DEG), None)
    assert cmd.lift_velocity < 0.0  # within tilt_settle: lower again


# --- closed loop against the fake world -------------------------------------------------
def test_up_surface_proposed_aligns_releases_and_withdraws_without_drag():
    world = FakeWorld(surface_pitch=-4.0 * DEG)
    ctl, _ = make(world)
    r = run(ctl, world)
    assert r.phases[-1] is Phase.DONE, ctl.events
    assert world.dragged == 0.0
    assert abs(world.tilt - world.surface_pitch) < THRESHOLD + 0.1 * DEG  # fork ended parallel
    assert Phase.ALIGNING in r.phases and Phase.WITHDRAWING in r.phases


def test_up_surface_without_tilt_control_halts_with_switch_on():
    # the paper's Case 2: the fork wedges and the limit switch never turns off
    world = FakeWorld(surface_pitch=-4.0 * DEG)
    ctl, _ = make(world, cls=NoTiltControl)
    r = run(ctl, world)
    assert r.phases[-1] is Phase.HALTED
    assert "limit switch still on" in ctl.halt_reason
    assert world.tilt == 0.0 and world.dragged == 0.0
    assert Phase.WITHDRAWING not in r.phases


def test_down_surface_aligns_after_release_then_withdraws():
    # the paper's Case 3: the switch turns off while the tip still carries the far end;
    # the controller must align before withdrawing
    world = FakeWorld(surface_pitch=2.0 * DEG)
    ctl, _ = make(world)
    r = run(ctl, world)
    assert r.phases[-1] is Phase.DONE, ctl.events
    i_align = r.phases.index(Phase.ALIGNING)
    i_withdraw = r.phases.index(Phase.WITHDRAWING)
    assert i_withdraw > i_align + 5  # it really waited for the tilt
    assert r.states[i_align].tilt < 1.0 * DEG  # switch released before the fork was aligned
    assert world.dragged == 0.0


def test_down_surface_without_tilt_control_drags():
    # the paper's Case 4: the switch releases with the tip still bearing -> drag
    world = FakeWorld(surface_pitch=2.0 * DEG)
    ctl, _ = make(world, cls=NoTiltControl)
    r = run(ctl, world)
    assert Phase.WITHDRAWING in r.phases
    assert world.dragged > 0.05


@pytest.mark.parametrize("tilt_deg", [-4.0, 2.5])
def test_withdrawal_follows_the_fork_tilt_line(tilt_deg):
    # the baseline goes from release straight to withdrawal: the line following is shared
    ctl, _ = make(FakeWorld(0.0), cls=NoTiltControl, withdraw_kp=2.0, release_extra_descent=0.0, switch_debounce=0.0)
    tilt = tilt_deg * DEG
    h0 = 1.0
    ctl.step(0.0, state(h=h0 + 0.001, tilt=tilt, switch=True), None)
    h, odo, dt = h0, 0.0, 0.02
    errors = []
    for k in range(1, 2000):
        t = k * dt
        cmd = ctl.step(t, state(h=h, tilt=tilt, switch=False, odo=odo), None)
        if cmd.phase is Phase.DONE:
            break
        assert cmd.phase is Phase.WITHDRAWING
        assert cmd.drive_velocity == pytest.approx(-ctl.params.withdraw_speed)
        assert cmd.tilt_reference == pytest.approx(tilt)
        # a lift with a 100 ms lag and a 1 mm/s bias, to make the P term work
        h += (0.8 * cmd.lift_velocity - 0.001) * dt
        odo += cmd.drive_velocity * dt
        w = -odo
        errors.append(h - (h0 + w * math.tan(tilt)))
    assert cmd.phase is Phase.DONE
    withdrawn = -odo
    assert withdrawn >= ctl.insertion * math.cos(tilt) + ctl.params.clear_margin - 0.01
    # with a P gain of 2/s the steady-state error to a 1 mm/s disturbance is <= ~3 mm;
    # a controller that ignored the line would be off by w*tan(tilt) = 40-80 mm
    assert max(abs(e) for e in errors) < 0.005


# --- safe stops -------------------------------------------------------------------------
def test_halt_after_too_many_invalid_frames_and_zero_motion_after():
    ctl, tracker = make(FakeWorld(0.0), max_invalid_frames=3)
    ctl.step(0.0, state(), CAM(0.0))
    tracker.override = [est(valid=False, reason="too few points") for _ in range(10)]
    phases = [ctl.step(0.02 * k, state(), CAM(0.02 * k)).phase for k in range(1, 6)]
    assert phases[:3] == [Phase.LOWERING] * 3 and phases[3] is Phase.HALTED
    assert "4 consecutive" in ctl.halt_reason and "too few points" in ctl.halt_reason
    # halted forever: zero motion and the tilt frozen where it was at the halt,
    # even when good data comes back
    tracker.override = []
    cmd = ctl.step(1.0, state(h=1.0, tilt=0.01), CAM(1.0))
    assert cmd == ForkCommand.hold(0.0, Phase.HALTED, ctl.halt_reason)


def test_one_good_frame_resets_the_invalid_count():
    ctl, tracker = make(FakeWorld(0.0), max_invalid_frames=3)
    ctl.step(0.0, state(), CAM(0.0))
    tracker.override = [est(valid=False)] * 3 + [est(0.0)] + [est(valid=False)] * 3
    for k in range(1, 8):
        assert ctl.step(0.02 * k, state(), CAM(0.02 * k)).phase is Phase.LOWERING


def test_halt_on_stale_truck_state():
    world = FakeWorld(0.0)
    ctl, _ = make(world, stale_timeout=0.3)
    r = run(ctl, world, drop_state_after=1.0, t_end=5.0)
    assert r.phases[-1] is Phase.HALTED and "stale" in ctl.halt_reason
    assert 1.25 <= r.times[-1] <= 1.4
    # no motion was commanded on stale data
    assert r.commands[-1].lift_velocity == 0.0 and r.commands[-1].drive_velocity == 0.0


def test_stale_state_is_judged_by_its_receive_stamp():
    ctl, _ = make(FakeWorld(0.0), stale_timeout=0.3)
    ctl.step(0.0, state(stamp=0.0), CAM(0.0))
    # a state that keeps arriving but was received (stamped) long ago is stale
    cmd = ctl.step(1.0, state(stamp=0.2), None)
    assert cmd.phase is Phase.HALTED and "stale" in ctl.halt_reason


def test_halt_on_missing_camera_frames_while_lowering():
    world = FakeWorld(0.0)
    ctl, _ = make(world, camera_timeout=0.5)
    r = run(ctl, world, drop_camera_after=1.0, t_end=5.0)
    assert r.phases[-1] is Phase.HALTED and "no usable camera frame" in ctl.halt_reason


def test_halt_on_no_state_at_all():
    ctl, _ = make(FakeWorld(0.0), stale_timeout=0.3)
    assert ctl.step(0.0, None, CAM(0.0)).phase is Phase.IDLE
    assert ctl.step(0.4, None, CAM(0.4)).phase is Phase.HALTED
    assert "no truck state" in ctl.halt_reason


def test_halt_on_non_finite_state():
    ctl, _ = make(FakeWorld(0.0))
    cmd = ctl.step(0.0, state(h=float("nan")), CAM(0.0))
    assert cmd.phase is Phase.HALTED and "non-finite" in ctl.halt_reason
    assert cmd.lift_velocity == 0.0


def test_halt_on_roll_beyond_the_pockets():
    ctl, tracker = make(FakeWorld(0.0), max_roll=2.0 * DEG)
    ctl.step(0.0, state(), CAM(0.0))
    tracker.override = [est(0.0, roll_deg=2.5)]
    assert ctl.step(0.02, state(), CAM(0.02)).phase is Phase.HALTED
    assert "roll" in ctl.halt_reason


def test_halt_on_overall_timeout():
    ctl, _ = make(FakeWorld(0.0, h_touch=-10.0), timeout=2.0, max_descent=100.0)
    r = run(ctl, FakeWorld(0.0, h_touch=-10.0), t_end=5.0)
    assert r.phases[-1] is Phase.HALTED and "timeout" in ctl.halt_reason


def test_halt_when_lowered_too_far_with_switch_on():
    # a stuck limit switch: the fork goes down freely but the switch never releases
    ctl, _ = make(FakeWorld(0.0), max_descent=0.2)
    h = 1.2
    for k in range(400):
        cmd = ctl.step(0.02 * k, state(h=h, switch=True), CAM(0.02 * k) if k % 10 == 0 else None)
        if cmd.phase is Phase.HALTED:
            break
        h += cmd.lift_velocity * 0.02
    assert cmd.phase is Phase.HALTED and "limit switch still on" in ctl.halt_reason
    assert 1.2 - h == pytest.approx(0.2, abs=0.005)


def test_halt_when_tracking_cannot_start():
    world = FakeWorld(0.0)
    ctl, tracker = make(world)
    tracker.fail_start = "crop holds 12 points, needs 500"
    cmd = ctl.step(0.0, world.state(), CAM(0.0))
    assert cmd.phase is Phase.HALTED and "needs 500" in ctl.halt_reason


def test_baseline_ignores_tracking_failures():
    world = FakeWorld(surface_pitch=0.0)
    ctl, tracker = make(world, cls=NoTiltControl)
    tracker.fail_start = "no pallet in view"
    r = run(ctl, world)
    assert tracker.start_calls == 1 and tracker.update_calls == 0
    assert r.phases[-1] is Phase.DONE, ctl.events


def test_switch_closing_again_while_withdrawing_halts_before_drag():
    # a horizontal fork backing out of a pallet on a 1 deg "up" surface meets the pallet's
    # low near end again: the heel bears (switch on) -> stop, instead of dragging it
    world = FakeWorld(surface_pitch=-1.0 * DEG)
    ctl, _ = make(world, cls=NoTiltControl)
    r = run(ctl, world)
    assert r.phases[-1] is Phase.HALTED and "limit switch closed again" in ctl.halt_reason
    assert Phase.WITHDRAWING in r.phases and world.dragged < 0.005


def test_witness_halts_when_switch_says_loaded_but_tracker_says_resting():
    ctl, tracker = make(FakeWorld(0.0), witness_height=0.03, witness_timeout=1.0, stall_timeout=100.0)
    h = 1.2
    ctl.step(0.0, state(h=h), CAM(0.0))
    for k in range(1, 200):
        t = 0.02 * k
        tracker.override = [est(0.0, height=0.05)]
        h -= 0.05 * 0.02
        cmd = ctl.step(t, state(h=h, switch=True), CAM(t) if k % 5 == 0 else None)
        if cmd.phase is Phase.HALTED:
            break
    assert cmd.phase is Phase.HALTED
    assert "sensors disagree" in ctl.halt_reason and "limit switch" in ctl.halt_reason
    assert 1.0 < t < 1.3


def test_release_waits_for_extra_descent():
    ctl, _ = make(FakeWorld(0.0), release_extra_descent=0.02)
    ctl.step(0.0, state(h=1.0), CAM(0.0))
    assert ctl.step(0.02, state(h=0.99, switch=False), None).phase is Phase.LOWERING
    assert ctl.step(0.04, state(h=0.975, switch=False), None).phase is Phase.LOWERING
    assert ctl.step(0.06, state(h=0.969, switch=False), None).phase in (Phase.ALIGNING, Phase.WITHDRAWING)


def test_params_from_config_are_si():
    p = ControllerParams.from_config(load_config().controller)
    assert p.tilt_threshold == pytest.approx(0.25 * DEG)
    assert p.max_roll == pytest.approx(2.0 * DEG)


def test_down_slope_pitfall_first_frame_after_release_is_not_enough():
    # On a "down" surface the switch opens before the pallet has turned: the first frame after
    # release can still say "parallel". One such frame must not start the withdrawal.
    ctl, tracker = make(FakeWorld(0.0), release_extra_descent=0.0, aligned_frames=2)
    ctl.step(0.0, state(h=1.0), CAM(0.0))
    ctl.step(0.02, state(h=0.99, switch=False), None)
    assert ctl.phase is Phase.ALIGNING
    tracker.override = [est(0.1)]
    assert ctl.step(0.04, state(h=0.985, switch=False), CAM(0.04)).phase is Phase.ALIGNING
    tracker.override = [est(0.9)]  # the lift's lag carried the fork on down: now it shows
    cmd = ctl.step(0.24, state(h=0.984, switch=False), CAM(0.24))
    assert cmd.phase is Phase.ALIGNING and cmd.tilt_reference == pytest.approx(0.9 * DEG)


def test_aligned_frames_must_come_with_the_fork_standing_still():
    ctl, tracker = make(FakeWorld(0.0), release_extra_descent=0.0, aligned_frames=2, stall_min_motion=0.003)
    ctl.step(0.0, state(h=1.0), CAM(0.0))
    ctl.step(0.02, state(h=0.99, switch=False), None)
    tracker.override = [est(0.1, height=0.01), est(0.1, height=0.01), est(0.1, height=0.01)]
    assert ctl.step(0.04, state(h=0.985, switch=False), CAM(0.04)).phase is Phase.ALIGNING
    # still sinking 5 mm between frames: not settled, count restarts
    assert ctl.step(0.24, state(h=0.980, switch=False), CAM(0.24)).phase is Phase.ALIGNING
    # settled: second consecutive aligned frame at the same height -> withdraw
    assert ctl.step(0.44, state(h=0.9795, switch=False), CAM(0.44)).phase is Phase.WITHDRAWING


def test_witness_halts_when_switch_says_released_but_tracker_says_carried():
    # a limit switch that drops out while the pallet is still carried (height offset ~0)
    ctl, tracker = make(FakeWorld(0.0), release_extra_descent=0.0, witness_release=0.003, witness_timeout=1.0)
    ctl.step(0.0, state(h=1.0), CAM(0.0))
    cmd = None
    for k in range(1, 100):
        tracker.override = [est(0.8, height=0.0005)]  # never aligned, never resting
        cmd = ctl.step(0.02 * k, state(h=0.999, switch=False), CAM(0.02 * k) if k % 10 == 0 else None)
        if cmd.phase is Phase.HALTED:
            break
    assert cmd.phase is Phase.HALTED
    assert "says released" in ctl.halt_reason and "still carried" in ctl.halt_reason


@pytest.mark.parametrize("bad", [dict(h=7.0), dict(h=-0.3), dict(tilt=20 * DEG)])
def test_halt_on_implausible_state(bad):
    ctl, _ = make(FakeWorld(0.0))
    cmd = ctl.step(0.0, state(**bad), CAM(0.0))
    assert cmd.phase is Phase.HALTED and "implausible" in ctl.halt_reason
    assert cmd.lift_velocity == 0.0 and cmd.drive_velocity == 0.0


@pytest.mark.parametrize(
    "bad, why",
    [
        (np.zeros((5, 2)), "shape"),
        (np.zeros((5, 3), dtype=np.int16), "dtype"),
        ([[0.0, 0.0, 1.0]], "not a numpy array"),
    ],
)
def test_malformed_camera_frame_halts_instead_of_crashing(bad, why):
    world = FakeWorld(0.0)
    ctl, tracker = make(world)
    ctl.step(0.0, state(), CAM(0.0))
    cmd = ctl.step(0.02, state(), Frame(bad, stamp=0.02))
    assert cmd.phase is Phase.HALTED and "malformed camera frame" in ctl.halt_reason and why in ctl.halt_reason
    assert tracker.update_calls == 0  # checked before it reaches the tracker


def test_a_tracker_bug_is_not_turned_into_a_bad_frame():
    class Buggy(FakeTracker):
        def update(self, points_C, state, *, prior_T_o_pallet=None):
            raise KeyError("a bug")

    tracker = Buggy(FakeWorld(0.0))
    ctl = UnloadController(ControllerParams(), KIN, tracker, ScheduledRunner(tracker, 0.0))
    ctl.step(0.0, state(), CAM(0.0))
    with pytest.raises(KeyError):
        ctl.step(0.02, state(), CAM(0.02))


def test_every_controller_key_reaches_the_params():
    cfg = load_config(overrides=["controller.max_frame_age_s=0.31", "controller.align_timeout_s=7.5",
                                 "controller.limit_switch_debounce_s=0.07", "controller.withdraw_drag_halt_m=0.002"])
    p = ControllerParams.from_config(cfg.controller)
    assert (p.max_frame_age, p.align_timeout, p.switch_debounce, p.withdraw_drag_halt) == (0.31, 7.5, 0.07, 0.002)


def test_no_withdrawal_while_the_tracker_says_the_pallet_is_still_carried():
    # a limit switch stuck "off": aligned, fork still, but the height offset says carried
    ctl, tracker = make(FakeWorld(0.0), release_extra_descent=0.0, witness_release=0.003, witness_timeout=1.0)
    ctl.step(0.0, state(h=1.0), CAM(0.0))
    phases = []
    for k in range(1, 100):
        tracker.override = [est(0.1, height=0.0005)]
        cmd = ctl.step(0.02 * k, state(h=0.999, switch=False), CAM(0.02 * k) if k % 10 == 0 else None)
        phases.append(cmd.phase)
        if cmd.phase is Phase.HALTED:
            break
    assert Phase.WITHDRAWING not in phases
    assert cmd.phase is Phase.HALTED and "says released" in ctl.halt_reason

