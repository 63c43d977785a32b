"""The controller waits, fork still, for the load check to judge (``TrackingEstimate.unjudged``).

An estimate the load check must judge and cannot (a sensor dropped out, the pallet's own
surfaces too loose in a frame) is neither used nor counted as an invalid frame: the fork
stops, and goes on once a valid estimate comes, or halts after ``unjudged_timeout``.
"""

import pytest
from fake_truck import FakeWorld
from palletrack.control import Phase
from palletrack.experiments.records import load_check_wait
from palletrack.tracking import TrackingEstimate

from test_control import CAM, make, state

UNJUDGED = "the load check (tracker.load_check_required) cannot judge this frame: no frame from guard"


def _unjudged(n):
    return [TrackingEstimate.invalid(UNJUDGED, unjudged=True) for _ in range(n)]


def test_the_fork_stands_still_while_the_load_check_cannot_judge_and_goes_on_after():
    # more unjudged frames than max_invalid_frames, longer than the stall guard: no halt
    ctl, tracker = make(FakeWorld(0.0), max_invalid_frames=3, stall_timeout=0.5, unjudged_timeout=2.0)
    ctl.step(0.0, state(), CAM(0.0))
    assert ctl.step(0.02, state(), CAM(0.02)).lift_velocity < 0  # lowering on good estimates
    tracker.override = _unjudged(50)
    cmds = [ctl.step(0.02 * k, state(), CAM(0.02 * k)) for k in range(2, 52)]  # 1 s of them
    assert all(c.phase is Phase.LOWERING for c in cmds)
    assert all(c.lift_velocity == 0.0 and c.drive_velocity == 0.0 for c in cmds)
    assert any(e.startswith("stopped: waiting for the load check") and "no frame from guard" in e for _, e in ctl.events)
    # a judged estimate: lowering again, the wait on record
    cmd = ctl.step(1.04, state(), CAM(1.04))
    assert cmd.phase is Phase.LOWERING and cmd.lift_velocity < 0
    assert any(e.startswith("the load check judges again after 1.0 s") for _, e in ctl.events)
    assert load_check_wait(ctl.events, 1.04) == pytest.approx(1.0, abs=0.03)  # the record reads it off the events


def test_a_load_check_that_never_judges_again_halts_after_the_timeout():
    ctl, tracker = make(FakeWorld(0.0), unjudged_timeout=0.5)
    ctl.step(0.0, state(), CAM(0.0))
    tracker.override = _unjudged(100)
    phases = [ctl.step(0.02 * k, state(), CAM(0.02 * k)).phase for k in range(1, 40)]
    halted_at = 0.02 * (phases.index(Phase.HALTED) + 1)
    assert 0.5 < halted_at <= 0.56
    assert "the load check could not judge the estimates for 0.5" in ctl.halt_reason and "no frame from guard" in ctl.halt_reason


def test_unjudged_frames_between_invalid_ones_do_not_reset_the_invalid_count():
    ctl, tracker = make(FakeWorld(0.0), max_invalid_frames=3, unjudged_timeout=5.0)
    ctl.step(0.0, state(), CAM(0.0))
    bad = TrackingEstimate.invalid("too few points")
    tracker.override = [bad, bad] + _unjudged(1) + [bad, bad]
    phases = [ctl.step(0.02 * k, state(), CAM(0.02 * k)).phase for k in range(1, 6)]
    assert phases[-1] is Phase.HALTED and "4 consecutive" in ctl.halt_reason


def test_the_wait_is_read_off_the_event_log():
    events = [(1.0, "lowering"), (2.0, "stopped: waiting for the load check (x)"), (2.5, "the load check judges again after 0.5 s"),
              (4.0, "stopped: waiting for the load check (y)"), (5.2, "halted: the load check could not judge ...")]
    assert load_check_wait(events, 9.0) == 1.7
    assert load_check_wait(events[:4], 9.0) == 5.5  # a wait still on at the end counts to the end
