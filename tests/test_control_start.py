"""The start of a descent: the fork stands still while the start frame's state settles, and
waits for a frame from every sensor (control.controller, ``start_settle``)."""

import numpy as np
import pytest

from fake_truck import FakeWorld
from palletrack.control import Phase

from test_control import CAM, DEG, make, state


# --- the start -------------------------------------------------------------------------
def test_the_fork_stands_still_until_the_start_frames_state_has_settled():
    """With ``start_settle`` the descent waits for that many seconds of truck states, and
    the start frame's state comes off lines through them: a noisy tilt reading, frozen into
    every later estimate, is averaged out."""
    rng = np.random.default_rng(2)
    ctl, tracker = make(FakeWorld(0.0), start_settle=0.6)
    seen = []
    tracker.start = lambda points, st: seen.append(st)
    tilts = 0.5 * DEG + 0.03 * DEG * rng.standard_normal(60)
    cmds = [ctl.step(0.02 * k, state(tilt=tilts[k], stamp=0.02 * k), CAM(0.02 * k)) for k in range(60)]
    first = next(k for k, c in enumerate(cmds) if c.phase is Phase.LOWERING)
    assert 0.6 <= 0.02 * first <= 0.62 and all(c.lift_velocity == 0.0 for c in cmds[:first])
    assert cmds[first].lift_velocity < 0
    (st,) = seen  # started once, on the frame of the step the descent began
    assert st.stamp == pytest.approx(0.02 * first)
    assert abs(st.tilt - 0.5 * DEG) < 0.02 * DEG


def test_with_several_sensors_the_start_waits_for_a_frame_from_each_at_most_the_camera_timeout():
    """The start builds every sensor's reference and the load check from its frames: one
    bundle without the guard camera (out at that moment) is not started on; a later one with
    it is. A guard that never comes back: after ``camera_timeout`` the start takes what
    there is (and the tracker says what it cannot build)."""
    from dataclasses import replace as _replace

    def bundle(t, with_guard):
        mast = _replace(CAM(t), sensor="mast")
        return _replace(mast, others=(_replace(CAM(t), sensor="guard"),) if with_guard else ())

    for guard_back_at in (1.0, None):
        ctl, tracker = make(FakeWorld(0.0), start_settle=0.6, camera_timeout=1.0)
        ctl.sensors = ("mast", "guard")
        started = []
        tracker.start = lambda points, st: started.append(st.stamp)
        for k in range(110):
            t = 0.02 * k
            with_guard = guard_back_at is not None and t >= guard_back_at
            ctl.step(t, state(stamp=t), bundle(t, with_guard) if k % 5 == 0 else None)
        expected = 1.0 if guard_back_at is not None else 1.7  # settle + camera_timeout, the next frame
        assert started == [pytest.approx(expected)], started
