"""Fast mode's settle rule (``palletrack.control.fast.settled``): withdraw only once the
pallet's pitch has stopped changing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.control import ControllerParams
from palletrack.control import fast
from palletrack.control.memory import Memory

PARAMS = ControllerParams.from_config(load_config().controller)
DEG = math.pi / 180.0


def memory_with(pitch_deg, hz=30.0) -> tuple[Memory, float]:
    m = Memory()
    t = 0.0
    for k, v in enumerate(pitch_deg):
        t = k / hz
        fast.record_pitch(PARAMS, m, t, v * DEG)
    return m, t


def test_a_still_pallet_is_settled_once_the_window_is_covered_not_before():
    w = PARAMS.fast_settle_window
    m, _ = memory_with([1.0] * int(30 * w))  # just short of the window
    assert not fast.settled(PARAMS, m, since=0.0)
    m, _ = memory_with([1.0] * int(30 * w + 2))
    assert fast.settled(PARAMS, m, since=0.0)


def test_a_sinking_bed_is_not_settled_noise_alone_does_not_hold_it():
    """sweep-7's bed sank at 0.2 deg/s 1.5 s after the release, 0.04 deg/s 3 s after; the
    pitch estimates' noise at 30 Hz is a few hundredths of a degree."""
    t = np.arange(0, 2.0, 1 / 30)
    m, _ = memory_with(0.2 * t)
    assert not fast.settled(PARAMS, m, since=0.0)
    rng = np.random.default_rng(1)
    m, _ = memory_with(1.0 + rng.normal(0.0, 0.03, t.size))
    assert fast.settled(PARAMS, m, since=0.0)


def test_estimates_before_the_aligning_phase_do_not_count():
    m, t_end = memory_with([1.0] * 60)
    assert not fast.settled(PARAMS, m, since=t_end - 0.5 * PARAMS.fast_settle_window)


def test_nan_pitch_is_not_kept():
    m, _ = memory_with([float("nan")] * 40)
    assert m.pallet_pitch == []


@pytest.mark.slow
def test_fast_mode_waits_for_a_sprung_bed_to_settle():
    """Closed loop, the physics as judge: sweep-7 (an empty pallet on a sprung bed 2.6 deg
    down) at 30 Hz. Its bed goes on sinking for ~3 s after the release; backing out at once
    (062c670) left the fork 0.49 deg off the pallet. Waiting for the pitch to settle
    (withdrawal 2.0 s later, final true relative tilt 0.19 deg; 0.25 deg with the truck
    state's reach and height smoothed, its estimate 0.225 deg: the controller stops re-aiming
    inside its 0.25 deg threshold by its estimate, and the truth is that estimate's error
    further)."""
    from test_withdrawal import SWEEP_RUN_7

    from palletrack.experiments.runner import run_scenario

    sets = [s for s in SWEEP_RUN_7 if not s.startswith(("controller.mode", "camera.rate_hz"))]
    sets += ["controller.mode=fast", "camera.rate_hz=30"]
    rec = run_scenario(load_config(), "flat-carton", controller="proposed", seed=951025, extra_overrides=sets).record
    assert rec.outcome == "completed", (rec.outcome, rec.outcome_reason)
    assert abs(rec.final_true_relative_tilt_deg) <= 0.30 and rec.drag_mm < 1.0  # 0.49 without the wait
