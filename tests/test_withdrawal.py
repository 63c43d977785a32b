"""The withdrawal's pallet check (``WithdrawalMonitor.check_estimate``) against offset series.

The fault-free series is the one the sweep's false alarm produced (flat-carton on a bed 2.59
deg down, fast mode, 3.8 mm depth noise, 28.6 Hz, 111 ms tracker latency, seed 951025; the
x offset of each withdrawal estimate from its prior, in mm, over the first 1.8 s, true drag
below 1.1 mm): a single first estimate as the zero (the code then) and a single estimate
past 4 mm halted it at the third estimate.
"""

from __future__ import annotations

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.control import ControllerParams
from palletrack.control.withdrawal import VOTES, WithdrawalMonitor
from palletrack.kinematics import ForkState, se3
from palletrack.tracking import TrackingEstimate

PARAMS = ControllerParams.from_config(load_config().controller)
FAULT_FREE_MM = [2.02, 0.83, -4.91, 0.18, 0.05, -1.41, -0.09, -1.56, 0.31, -1.49, -1.22, 0.07, -1.71, -1.56, 0.06,
                 -2.99, 0.67, -3.83, -2.29, -0.20]


def monitor() -> WithdrawalMonitor:
    state = ForkState(reach=0.1, fork_height=0.3, tilt=0.0, limit_switch=False, odometry=0.0, stamp=0.0)
    return WithdrawalMonitor(PARAMS, 1.0, 0.0, state, (np.eye(4), 0.0))


def feed(series_m, travel_m=None, reach_offset_m=None):
    """Reasons (None or the halt) for estimates offset along x by ``series_m`` from their
    prior, the prior ``travel_m`` back from the anchor, passed ``reach_offset_m``."""
    m, out = monitor(), []
    n = len(series_m)
    travel = np.zeros(n) if travel_m is None else travel_m
    for dx, w, r in zip(series_m, travel, np.zeros(n) if reach_offset_m is None else reach_offset_m):
        prior = se3.translation(w, 0.0, 0.0)
        est = TrackingEstimate(valid=True, T_o_pallet=se3.translation(w + dx, 0.0, 0.0))
        out.append(m.check_estimate(est, prior, r))
    return out


def test_the_sweeps_fault_free_series_does_not_halt():
    assert feed(np.array(FAULT_FREE_MM) / 1000) == [None] * len(FAULT_FREE_MM)


def test_one_noisy_estimate_past_the_threshold_does_not_halt_two_do():
    d = PARAMS.withdraw_drag_halt
    assert feed([0.0, 0.0, 0.0, -2 * d, 0.0, 0.0]) == [None] * 6
    reasons = feed([0.0, 0.0, 0.0, -1.8 * d, 0.0, -1.8 * d])
    assert reasons[:5] == [None] * 5 and "closer to the truck" in reasons[5]


def test_two_estimates_just_past_the_threshold_with_a_good_third_do_not_halt():
    """The votes and their mean: sweep runs 188, 203 and 218 halted on two estimates
    4.0-4.1 mm past with the third near zero (true drag <= 0.05 mm)."""
    d = PARAMS.withdraw_drag_halt
    assert feed([0.0, -1.05 * d, 0.2 * d, -1.05 * d]) == [None] * 4


def test_the_reach_readings_noise_is_taken_out():
    """Frames whose reach reads 1.5 x the threshold less than the smoothed reading put the
    pallet that much closer in o; the controller's reach offset takes it out."""
    d = PARAMS.withdraw_drag_halt
    series = [-1.5 * d] * 5
    assert feed(series)[-1] is not None
    assert feed(series, reach_offset_m=[1.5 * d] * 5) == [None] * 5


def test_the_reach_readings_are_averaged_around_a_stamp_their_motion_kept():
    from palletrack.control.history import StateHistory

    h = StateHistory(span_s=2.0)
    rng = np.random.default_rng(0)
    for k in range(100):  # 50 Hz; the carriage moves 6 mm forward between 1.0 and 1.2 s
        true = 0.1 + 0.006 * min(max((k / 50 - 1.0) / 0.2, 0.0), 1.0)
        h.add(ForkState(reach=true + rng.normal(0.0, 0.002), fork_height=0.3, tilt=0.0, limit_switch=False, stamp=k / 50))
    assert h.mean_reach(0.5, 0.06) == pytest.approx(0.1, abs=0.0015)  # 7 readings: noise / 2.6
    assert h.mean_reach(1.6, 0.06) == pytest.approx(0.106, abs=0.0015)  # the motion kept
    assert h.mean_reach(5.0, 0.06) is None


def test_odometry_drift_within_its_allowance_does_not_halt_a_faster_creep_does():
    """Odometry off by 0.8 x ``withdraw_odometry_drift`` of the travel over 1.2 m looks like a
    creep of that rate: allowed. A pallet creeping at 2 x that rate halts, once past
    ``withdraw_drag_halt`` + the allowance."""
    eps, d = PARAMS.withdraw_odometry_drift, PARAMS.withdraw_drag_halt
    travel = np.linspace(0.0, 1.2, 120)
    assert feed(-0.8 * eps * travel, travel) == [None] * 120
    creep = -2.0 * eps * travel
    reasons = feed(creep, travel)
    halted = next(i for i, r in enumerate(reasons) if r)
    first_past = next(i for i, (c, w) in enumerate(zip(creep, travel)) if c < -(d + eps * w))
    assert first_past <= halted <= first_past + VOTES[0] and "closer" in reasons[halted]


@pytest.mark.parametrize("rate_mm", [1.0, 3.0])
def test_a_growing_drag_halts_within_the_votes(rate_mm):
    """The pallet following the fork by ``rate_mm`` per estimate from the first (noisy)
    estimate: it halts at most ``VOTES[0] - 1`` estimates after the first one past the
    threshold, nothing of the drag taken as a zero."""
    rng = np.random.default_rng(0)
    series = -np.arange(1, 40) * rate_mm / 1000 + rng.normal(0.0, 0.0005, 39)
    reasons = feed(series)
    first_past = next(i for i, dx in enumerate(series) if dx < -PARAMS.withdraw_drag_halt)
    halted = next(i for i, r in enumerate(reasons) if r)
    assert first_past <= halted <= first_past + VOTES[0] - 1
    assert "follows the fork" in reasons[halted]


def test_odometry_that_stops_counting_halts_as_further():
    """Frozen odometry: the prior stays put while the truck backs away, so the pallet seems
    to move away by the travel (11 mm per estimate): halted at the first estimate past 30 mm."""
    reasons = feed([0.0, 0.001, -0.001] + [0.011 * k for k in range(1, 10)])
    halted = next(i for i, r in enumerate(reasons) if r)
    assert halted == 3 + 2 and "odometry frozen or slipping" in reasons[halted]  # 33 mm


#: The sweep's run 7 (code at main ac742a4 halted it 0.5 s into the withdrawal, 0.62 mm of true drag).
SWEEP_RUN_7 = (
    "controller.mode=fast sim.surface.kind=bed sim.surface.direction=down sim.bed.angle_with_loads_deg=1.6 "
    "sim.bed.angle_with_pallet_deg=2.59 sim.load.kind=none sim.contact.tine_friction=0.531 "
    "sim.contact.surface_friction=0.675 sim.initial.pallet_clearance_m=0.052 camera.rate_hz=28.571428571428573 "
    "sim.camera.noise_sigma_m=0.00378 sim.camera.noise_sigma_fraction=0.00034 sim.camera.invalid_fraction=0.001 "
    "sim.tracker_latency_s=0.111 sim.sensors.fork_height_noise_m=0.00065 sim.sensors.reach_noise_m=0.00184 "
    "sim.sensors.tilt_noise_deg=0.0016 sim.sensors.odometry_noise_fraction=0.003 sim.tilt.deadband_deg=0.065 "
    "sim.tilt.time_constant_s=0.28 sim.lift.time_constant_s=0.39 tracker.num_threads=1 sim.camera.raycast_threads=1 "
    "sim.camera.backend=renderer"
).split()


@pytest.mark.slow
def test_the_sweeps_run_7_with_its_old_landing_halts_before_the_pallet_slides():
    """Closed loop, the physics as judge. With the landing speed of code ac742a4 the tines
    bear on the pocket and the pallet goes with the fork: without the pallet check the run
    ends ``dragged`` (5.3 mm). Measured at dc769da: halted "8.4 mm closer", 3.5 mm of true
    drag, before the 5 mm limit."""
    from palletrack.experiments.runner import run_scenario

    sets = [*SWEEP_RUN_7, "controller.fast.contact_speed_max_m_s=0.10"]
    rec = run_scenario(load_config(), "flat-carton", controller="proposed", seed=951025, extra_overrides=sets).record
    assert rec.outcome == "halted" and "follows the fork" in rec.halt_reason, (rec.outcome, rec.outcome_reason)
    assert rec.drag_mm <= 5.0


@pytest.mark.slow
def test_the_sweeps_run_7_lands_slowly_enough_to_withdraw_without_drag():
    """Fast mode lands at the paper's speed near contact (``fast.contact_speed_max_m_s``):
    the lift's lag then carries the fork only ~20 mm past the release and the tines stay
    clear of the pocket, so the same run completes (measured: drag 0.0 mm, 12.2 s)."""
    from palletrack.experiments.runner import run_scenario

    rec = run_scenario(load_config(), "flat-carton", controller="proposed", seed=951025, extra_overrides=SWEEP_RUN_7).record
    assert rec.outcome == "completed", (rec.outcome, rec.outcome_reason)
    assert rec.drag_mm < 1.0
