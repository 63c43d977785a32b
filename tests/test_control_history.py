"""The truck-state history: the fork state at a frame's stamp (control.history)."""

import math

import numpy as np
import pytest

from palletrack.control import StateHistory
from palletrack.kinematics import ForkState

DEG = math.pi / 180


def state(t, h=1.1, tilt=0.0, switch=True, odo=0.0):
    return ForkState(reach=0.0, fork_height=h, tilt=tilt, limit_switch=switch, odometry=odo, stamp=t)


def test_history_is_exact_for_a_fork_tilting_at_a_constant_rate():
    h = StateHistory(1.0)
    rate = 3.0 * DEG  # rad/s
    for k in range(50):
        t = 0.02 * k
        h.add(state(t, tilt=rate * t, h=1.0 - 0.05 * t))
    for t in (0.013, 0.5, 0.977):
        s = h.at(t)
        assert s.tilt == pytest.approx(rate * t, abs=1e-12)
        assert s.fork_height == pytest.approx(1.0 - 0.05 * t, abs=1e-12)
        assert s.stamp == t


def test_history_error_for_an_accelerating_tilt_is_within_the_bound():
    h = StateHistory(1.0)
    w, amp, dt = 2 * math.pi * 1.0, 3.0 * DEG, 0.02  # 1 Hz oscillation, |tilt''| <= amp w^2
    for k in range(60):
        h.add(state(dt * k, tilt=amp * math.sin(w * dt * k)))
    ts = np.linspace(0.2, 1.1, 200)
    err = max(abs(h.at(t).tilt - amp * math.sin(w * t)) for t in ts)
    assert err <= dt**2 / 8 * amp * w**2 * 1.001
    assert err > 0.1 * dt**2 / 8 * amp * w**2  # the bound is tight, not vacuous


def test_history_smoothing_averages_the_reach_and_height_noise_and_follows_a_steady_motion():
    """With ``smoothing_s`` the reach and fork height at a stamp come off a line through
    the readings up to it: a fork lowering at a constant rate exactly, white reading noise
    cut to about 2/sqrt(n) of a reading's (n = 11 in 0.2 s at 50 Hz), whether or not later
    readings have arrived since (a frame's state does not depend on when it arrived); the
    tilt stays the interpolated one (it changes its rate while the fork aligns)."""
    rng = np.random.default_rng(3)
    plain, smooth = StateHistory(1.0), StateHistory(1.0, smoothing_s=0.2)
    rate, sigma = -0.05, 0.0005
    errs = {"plain": [], "on arrival": []}
    arrival = {}

    def err(st, t):
        return st.reach - 0.3, st.fork_height - (1.0 + rate * t)

    for k in range(600):
        t = 0.02 * k
        s = ForkState(reach=0.3 + sigma * rng.standard_normal(), fork_height=1.0 + rate * t + sigma * rng.standard_normal(),
                      tilt=0.01 * k, limit_switch=True, stamp=t)
        plain.add(s)
        smooth.add(s)
        if k >= 20 and k % 5 == 0:  # a frame stamped at this reading
            errs["plain"].append(err(plain.at(t), t))
            errs["on arrival"].append(err(smooth.at(t), t))
            arrival[k] = (t, smooth.at(t))
            if k - 10 in arrival:  # the frame of 0.2 s ago, asked again now: the same state
                t0, then = arrival[k - 10]
                assert smooth.at(t0) == then
            t0 = t - 0.2
            assert smooth.at(t0 + 0.01).tilt == pytest.approx(0.01 * (t0 + 0.01) / 0.02)  # interpolated, not smoothed
    rms = {n: np.sqrt(np.mean(np.square(e), axis=0)) / sigma for n, e in errs.items()}
    assert np.all(rms["plain"] > 0.85), rms  # a reading's own noise
    assert np.all(rms["on arrival"] < 0.7), rms  # 2/sqrt(11) = 0.60
    steady = StateHistory(1.0, smoothing_s=0.2)
    for k in range(30):
        steady.add(ForkState(reach=0.3, fork_height=1.0 + rate * 0.02 * k, tilt=0.0, limit_switch=True, stamp=0.02 * k))
    assert steady.at(0.45).fork_height == pytest.approx(1.0 + rate * 0.45, abs=1e-12)
    assert steady.at(0.58).fork_height == pytest.approx(1.0 + rate * 0.58, abs=1e-12)  # the newest: one-sided


def test_the_settled_state_averages_the_tilt_too_and_follows_a_fork_moving_steadily():
    """The start frame's state (``settled``): tilt, reach and height off lines through the
    window's readings -- a still fork's reading noise cut to about 2/sqrt(n) (n = 31 in
    0.6 s at 50 Hz: 0.36), a fork tilting at a constant rate followed exactly."""
    rng = np.random.default_rng(5)
    sigma = 0.03 * DEG
    errs = []
    for trial in range(40):
        h = StateHistory(1.0)
        for k in range(40):
            h.add(ForkState(reach=0.3, fork_height=1.1, tilt=1.0 * DEG + sigma * rng.standard_normal(), limit_switch=True,
                            stamp=0.02 * k))
        errs.append((h.settled(0.78, 0.6).tilt - 1.0 * DEG, h.at(0.78).tilt - 1.0 * DEG))
    rms = np.sqrt(np.mean(np.square(errs), axis=0)) / sigma
    assert rms[0] < 0.5 and rms[1] > 0.75, rms
    moving = StateHistory(1.0)
    for k in range(40):
        moving.add(state(0.02 * k, tilt=2.0 * DEG * 0.02 * k, h=1.1 - 0.05 * 0.02 * k))
    s = moving.settled(0.7, 0.6)
    assert s.tilt == pytest.approx(2.0 * DEG * 0.7, abs=1e-12) and s.fork_height == pytest.approx(1.1 - 0.05 * 0.7, abs=1e-12)
    assert moving.settled(-0.1, 0.6) is None
    short = StateHistory(1.0)
    short.add(state(0.0, tilt=0.1))
    short.add(state(0.02, tilt=0.2))
    assert short.settled(0.01, 0.6) == short.at(0.01)  # two readings: no line, interpolated


def test_history_answers_only_inside_what_it_knows():
    h = StateHistory(0.5, max_extrapolation_s=0.05)
    for k in range(100):
        h.add(state(0.02 * k, tilt=0.01 * k))
    assert h.at(1.98 - 0.6) is None  # dropped: older than the span
    assert h.at(1.98 + 0.04).tilt == pytest.approx(0.01 * (99 + 2))  # short linear extrapolation
    assert h.at(1.98 + 0.06) is None
    with pytest.raises(ValueError):
        h.add(state(1.0))  # not newer
