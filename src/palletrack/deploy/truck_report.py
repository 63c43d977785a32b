"""What truck-sim reports beyond the episode's record (``results.json``'s ``truck_sim``), and
``--check-speed``: how fast this machine runs a scenario's physics and camera."""

from __future__ import annotations

import math
import os
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from ..config import Config
from ..control import ForkCommand, Phase
from ..link import CommandLink
from .clock import ScaledClock
from .linked_truck import LinkedTruck
from .sim_camera import CameraPublisher

if TYPE_CHECKING:
    from .truck_sim import TruckSimOptions

__all__ = ["link_report", "measure_speed"]


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)) * 1000.0, 2) if values else None


def _camera_report(camera: CameraPublisher, opts: TruckSimOptions) -> dict:
    return {
        "published": camera.published,
        "skipped_busy": camera.skipped,
        "latency_ms": {"median": _pct(camera.latency_s, 50), "p99": _pct(camera.latency_s, 99),
                       "max": _pct(camera.latency_s, 100)},
        "encoding": opts.depth_encoding,
    }


def link_report(truck: LinkedTruck, link: CommandLink, cameras: list[CameraPublisher], clock: ScaledClock, log_ep,
                opts: TruckSimOptions) -> dict:
    """``camera``: the first (reference) camera's publishing; ``sensors``: every camera's
    by sensor name (with ``sensors:`` listed; else empty)."""
    lags, work = truck.stats.lags_s, truck.stats.work_s
    for trip in truck.stats.trips:
        trip.settle(log_ep)
    paced = log_ep.t[: len(lags)]
    span_sim = float(paced[-1] - paced[0]) if len(lags) > 1 else 0.0
    return {
        "rate_factor": clock.rate_factor,
        "sim_t0_clock_s": truck.t0,  # truck clock (scaled time.monotonic) at sim t = 0
        "tick_lag_ms": {"median": _pct(lags, 50), "p99": _pct(lags, 99), "max": _pct(lags, 100)},
        # a tick's own work (physics, logging, link) out of its 20 ms x rate factor: the pacing's headroom
        "tick_work_ms": {"median": _pct(work, 50), "p99": _pct(work, 99), "max": _pct(work, 100)},
        "max_lag_s": opts.max_lag_s,
        "kept_up": not truck.behind,
        "slips_before_armed": truck.stats.slips,
        "paced_sim_s": round(span_sim, 3),
        "states_sent": truck.stats.states_sent,
        "commands_accepted": link.receiver.accepted,
        "commands_lost": link.receiver.lost,
        "rejected": dict(link.rejected),
        "first_command_at_s": truck.stats.first_command_at,
        "armed_at_s": truck.stats.armed_at,
        "watchdog_timeout_s": link.watchdog.timeout_s,
        "watchdog_trips": [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in vars(tr).items()}
                           for tr in truck.stats.trips],
        "end_reason": truck.reason,
        # how far the truck truly moved over the episode (max - min of the simulator's truth)
        "truth_range": {f"{k}_{u}": float(np.ptp(log_ep.truth[k])) if len(log_ep.t) else 0.0
                        for k, u in (("fork_height", "m"), ("tilt", "rad"), ("chassis_x", "m"))},
        "camera": _camera_report(cameras[0], opts),
        "sensors": {c.sensor: _camera_report(c, opts) for c in cameras} if truck.env.cfg.sensors else {},
    }


def measure_speed(cfg: Config, scenario: str, seconds: float = 3.0, overrides=(), seed: int | None = None) -> dict:
    """How fast this machine runs ``scenario``: physics alone while lowering (``seconds`` of
    simulated time, unpaced) and the depth camera's frame time (in a thread, as truck-sim runs
    it). Real time needs a physics real-time factor above 1 and the camera's share of a core
    (frame time x camera rate) below 1."""
    from ..sim import DepthCamera, UnloadEnv

    env = UnloadEnv(cfg, scenario, overrides=overrides, seed=seed, camera=False)
    try:
        env.reset()
        cmd = ForkCommand(lift_velocity=-env.cfg.controller.lower_speed_m_s, tilt_reference=env.physics.tilt(),
                          drive_velocity=0.0, phase=Phase.LOWERING)
        n = max(1, int(round(seconds / env.control_period)))
        steps = []
        for _ in range(n):
            t0 = time.perf_counter()
            env.step(cmd)
            steps.append(time.perf_counter() - t0)
        c = env.cfg.sim.camera
        frames: list[float] = []
        backend: list[str] = []

        def render() -> None:  # in a thread of its own, like CameraPublisher
            cam = DepthCamera(env.physics.model, env.physics.data, env.intrinsics, backend=c.backend,
                              noise_sigma_m=c.noise_sigma_m, noise_sigma_fraction=c.noise_sigma_fraction,
                              invalid_fraction=c.invalid_fraction, raycast_threads=c.raycast_threads)
            backend.append(cam.backend)
            rng = np.random.default_rng(0)
            try:
                for _ in range(6):
                    t0 = time.perf_counter()
                    cam.cloud(rng)
                    frames.append(time.perf_counter() - t0)
            finally:
                cam.close()

        th = threading.Thread(target=render)
        th.start()
        th.join()
    finally:
        env.close()
    physics_rtf = n * env.control_period / sum(steps)
    frame_s = float(np.median(frames[1:]))  # the first frame warms the renderer up
    share = frame_s * env.cfg.camera.rate_hz
    return {
        "scenario": scenario,
        "physics_rtf": round(physics_rtf, 2),
        "physics_step_ms": {"median": _pct(steps, 50), "p99": _pct(steps, 99), "max": _pct(steps, 100)},
        "camera_backend": backend[0],
        "camera_frame_ms": round(frame_s * 1000.0, 1),
        "camera_rate_hz": env.cfg.camera.rate_hz,
        "camera_core_share": round(share, 2),
        "real_time_likely": physics_rtf > 1.25 and share < 0.8,
        "load_1min": round(os.getloadavg()[0], 2),
    }
