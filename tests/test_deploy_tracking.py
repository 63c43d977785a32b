"""Tracking in a worker process (``palletrack run --tracking process``): the same estimates as
in the loop's own process, the runner's contract (one job at a time, a newer frame replaces
the waiting one), a failing worker surfacing as an error. Synthetic frames; no MuJoCo."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.control import ScheduledRunner
from palletrack.control.tracking_runner import TrackingJob
from palletrack.deploy.tracking_process import ProcessRunner
from palletrack.kinematics import make_kinematics
from palletrack.synthetic import DepthNoise, descent_sequence, make_synthetic_camera, pallet_model
from palletrack.tracking import make_tracker
from palletrack.tracking.frame import Frame


@pytest.fixture(scope="module")
def descent():
    cfg = load_config()
    kin = make_kinematics(cfg)
    p = cfg.pallet
    model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="carton")
    cam = make_synthetic_camera(cfg, DepthNoise(sigma_m=0.002), seed=1)
    frames = list(descent_sequence(kin, cam, model, p.height_m, start_height=1.2, descent=4 * 0.05 / 30.0, speed=0.05,
                                   rate_hz=30.0, landing_fraction=0.2, settle_descent=0.06,
                                   surface_pitch=math.radians(-3.0)))
    jobs = [TrackingJob(Frame(f.points_C.astype(np.float32), f.state.stamp, "synthetic", k), f.state,
                        "start" if k == 0 else "update") for k, f in enumerate(frames)]
    return cfg, jobs


def _wait(runner, n: int, timeout: float = 60.0) -> list:
    out, t_end = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < t_end:
        out += runner.poll(time.monotonic())
        time.sleep(0.01)
    return out


def test_the_worker_process_gives_the_estimates_of_the_loops_own_process(descent):
    cfg, jobs = descent
    local = ScheduledRunner(make_tracker(cfg), latency_s=0.0)
    runner = ProcessRunner(cfg)
    try:
        got = []
        for job in jobs:  # one at a time: nothing is superseded
            runner.submit(job, time.monotonic())
            got += _wait(runner, 1)
            local.submit(job, 0.0)
        want = local.poll(1.0)
    finally:
        runner.close()
    assert [r.job.frame.seq for r in got] == [r.job.frame.seq for r in want] == list(range(len(jobs)))
    assert got[0].error is None and got[0].estimate is None  # the start
    for g, w in zip(got[1:], want[1:]):
        assert g.estimate.valid and w.estimate.valid
        # the same tracker, the same frames: bit for bit
        assert g.estimate.relative_tilt == w.estimate.relative_tilt
        assert g.estimate.height_offset == w.estimate.height_offset
        np.testing.assert_array_equal(g.estimate.T_o_pallet, w.estimate.T_o_pallet)
        assert g.compute_s > 0.0


def test_a_newer_frame_replaces_the_waiting_one(descent):
    cfg, jobs = descent
    runner = ProcessRunner(cfg)
    try:
        runner.submit(jobs[0], 0.0)  # runs
        for job in jobs[1:]:  # jobs[1] waits, then each newer one takes its place
            runner.submit(job, 0.0)
        got = _wait(runner, 2)
        time.sleep(0.3)
        got += runner.poll(time.monotonic())
    finally:
        runner.close()
    assert [r.job.frame.seq for r in got] == [0, len(jobs) - 1]
    assert runner.dropped == len(jobs) - 2


def test_a_failing_tracker_process_is_an_error_in_the_loop(descent):
    cfg, jobs = descent
    runner = ProcessRunner(cfg)
    try:
        bad = TrackingJob(Frame(np.zeros((4, 4, 2), np.float32), 0.0), jobs[0].state, "update")
        runner.submit(jobs[0], 0.0)
        _wait(runner, 1)
        runner.submit(bad, 0.0)  # a malformed cloud: the tracker raises, the worker reports it
        with pytest.raises(RuntimeError, match="tracking process failed"):
            t_end = time.monotonic() + 30
            while time.monotonic() < t_end:
                runner.poll(time.monotonic())
                time.sleep(0.01)
    finally:
        runner.close()
