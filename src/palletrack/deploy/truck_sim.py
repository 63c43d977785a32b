"""``palletrack truck-sim``: the MuJoCo world as a truck on the link, paced to the wall clock.

One control period (20 ms) of physics per tick, each tick started when the (scaled) wall
clock reaches its simulated time; in it the truck

1. sends the state measured at that instant (:class:`~palletrack.link.CommandLink`, to the
   source of the last valid command or ``peer``), with ``COMMAND_WATCHDOG_TRIPPED`` while its
   watchdog holds it;
2. reads the commands that arrived and applies what the link's rules say (the watchdog, the
   stop flag, DONE/HALTED) to the simulated hydraulics;
3. at the camera's instants, copies the physics state and hands it to a worker thread that
   renders the depth image and publishes it over zenoh (:class:`CameraPublisher`), so the
   rendering (~100 ms here under load) never holds up the 50 Hz loop.

The episode is :func:`palletrack.sim.run_episode`'s, with :class:`LinkedTruck` in the
controller's seat: it ends when the controller reports DONE or HALTED over the link, when
the link is lost, or at the scenario's time limit; then ``results.json`` is written from the
simulator's ground truth with the keys of ``palletrack simulate`` (the estimate columns are
empty: the estimates live in the controller's process), plus what happened on the link.

It cannot run faster than the machine allows: once the controller has armed the truck, a
tick that starts more than ``max_lag_s`` (0.5 s) late halts the episode ("cannot keep up")
and the command exits with status 3; before that, nothing moves and a late tick only
restarts the clock. Every tick's lateness is in ``results.json``.
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import Config, ConfigError, config_to_yaml
from ..control import ForkCommand, Phase
from ..link import CommandLink, parse_address
from ..link.convert import to_control_phase
from .clock import LOOP_NICE, ScaledClock, raise_loop_priority
from .errors import SetupError
from .ros_msgs import CAMERA_INFO_TYPE, IMAGE_TYPE, CameraInfo, Stamp, depth_image, encode_camera_info, encode_image, topic_key

__all__ = ["TruckSimOptions", "TruckSimResult", "LinkedTruck", "CameraPublisher", "run_truck_sim", "measure_speed",
           "EXIT_BEHIND"]

EXIT_BEHIND = 3  # the simulation could not keep up with the wall clock


@dataclass
class TruckSimOptions:
    bind: str = "127.0.0.1:47100"
    peer: str | None = None
    seed: int | None = None
    out: Path = Path("out/truck-sim")
    command_timeout_s: float | None = None  # None: link.command_timeout_s
    rate_factor: float = 1.0
    zenoh_listen: list[str] | None = None  # None: tcp/<bind host>:<link.zenoh_port>
    depth_encoding: str = "16UC1"
    connect_timeout_s: float = 60.0  # no controller's command within this long: give up
    link_lost_s: float = 2.0  # armed once, then no valid command this long: the episode ends
    max_lag_s: float = 0.5  # a tick later than this once armed: the episode halts (the controller's stale timeout)
    settle_s: float = 1.0  # after DONE/HALTED, physics holding still (measured, not paced)


@dataclass
class TruckSimResult:
    record: dict
    exit_code: int
    path: Path


class CameraPublisher:
    """Renders depth frames from a copy of the physics state in a worker thread and
    publishes them (``sensor_msgs/Image`` + ``CameraInfo``, CDR) over a zenoh session.

    ``capture(data, stamp_ns)`` copies ``data`` and returns at once; if the worker is
    still busy with the previous frame, the frame is skipped and counted."""

    def __init__(self, model, intrinsics, cam_cfg, seed: int, session, domain_id: int, image_topic: str,
                 info_topic: str, encoding: str, clock: ScaledClock, frame_id: str = "camera_depth_optical_frame"):
        import mujoco

        from ..sim import DepthCamera

        self._mujoco = mujoco
        self.model = model
        self.intrinsics = intrinsics
        self.encoding = encoding
        self.frame_id = frame_id
        self.clock = clock
        self._snap = mujoco.MjData(model)
        self._pub_image = session.declare_publisher(topic_key(domain_id, image_topic, IMAGE_TYPE))
        self._pub_info = session.declare_publisher(topic_key(domain_id, info_topic, CAMERA_INFO_TYPE))
        i = intrinsics
        self._info = (i.height, i.width, (i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0))
        self._rng = np.random.default_rng([seed, 7])
        self._cv = threading.Condition()
        self._job: int | None = None
        self._closed = False
        self._error: BaseException | None = None
        self.published = 0
        self.skipped = 0
        self.latency_s: list[float] = []  # capture to published, on the scaled clock
        self.backend: str | None = None
        self.fallback_reason: str | None = None
        self._ready = threading.Event()
        make = lambda: DepthCamera(model, self._snap, intrinsics, backend=cam_cfg.backend,  # noqa: E731
                                   noise_sigma_m=cam_cfg.noise_sigma_m, noise_sigma_fraction=cam_cfg.noise_sigma_fraction,
                                   invalid_fraction=cam_cfg.invalid_fraction, raycast_threads=cam_cfg.raycast_threads)
        self._thread = threading.Thread(target=self._work, args=(make,), name="truck-sim-camera", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            raise RuntimeError("the depth camera could not start") from self._error

    def _work(self, make: Callable) -> None:
        try:
            cam = make()  # a GL context belongs to the thread that made it
        except BaseException as exc:
            self._error = exc
            self._ready.set()
            return
        self.backend, self.fallback_reason = cam.backend, cam.fallback_reason
        self._ready.set()
        try:
            while True:
                with self._cv:
                    while self._job is None and not self._closed:
                        self._cv.wait()
                    if self._closed:
                        return
                    stamp_ns = self._job
                z = cam.cloud(self._rng)[..., 2]
                stamp = Stamp.from_ns(stamp_ns)
                h, w, k = self._info
                info = CameraInfo(stamp, self.frame_id, h, w, "plumb_bob", (0.0,) * 5, k)
                self._pub_info.put(encode_camera_info(info))
                self._pub_image.put(encode_image(depth_image(stamp, self.frame_id, z, self.encoding)))
                self.latency_s.append(self.clock.now() - stamp_ns * 1e-9)
                self.published += 1
                with self._cv:
                    self._job = None
        except BaseException as exc:  # re-raised in the loop's thread by check()
            self._error = exc
        finally:
            cam.close()

    def check(self) -> None:
        if self._error is not None:
            raise RuntimeError("the depth camera thread failed") from self._error

    def capture(self, data, stamp_ns: int) -> bool:
        self.check()
        with self._cv:
            if self._job is not None:
                self.skipped += 1
                return False
            self._mujoco.mj_copyData(self._snap, self.model, data)
            self._job = stamp_ns
            self._cv.notify()
        return True

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=5.0)
        self._pub_image.undeclare()
        self._pub_info.undeclare()


@dataclass
class _Trip:
    last_command_at: float  # truck clock (s)
    tripped_at: float  # last command + timeout
    hold_applied_at: float  # start of the first tick that applied the hold
    sim_t: float
    fork_height_at_hold: float  # true (m)
    chassis_x_at_hold: float
    fork_height_after_s: float = float("nan")  # true, one second (sim) later (or at the end): the lift's lag
    chassis_x_after_s: float = float("nan")

    def settle(self, log_ep) -> None:
        """Fill in where the fork and chassis were one second after the hold, from the log."""
        i = min(int(np.searchsorted(log_ep.t, self.sim_t + 1.0)), len(log_ep.t) - 1)
        self.fork_height_after_s = float(log_ep.truth["fork_height"][i])
        self.chassis_x_after_s = float(log_ep.truth["chassis_x"][i])


@dataclass
class LinkStats:
    lags_s: list[float] = field(default_factory=list)
    trips: list[_Trip] = field(default_factory=list)
    first_command_at: float | None = None
    armed_at: float | None = None
    states_sent: int = 0
    slips: int = 0  # ticks late by more than max_lag_s before the truck was armed (clock restarted)


class LinkedTruck:
    """The controller's seat in :func:`palletrack.sim.run_episode`, filled by the link: each
    ``step`` paces to the clock, sends the state, takes the commands, and returns what the
    truck applies (phase: the remote controller's as last received)."""

    def __init__(self, env, link: CommandLink, clock: ScaledClock, camera: CameraPublisher | None,
                 opts: TruckSimOptions, log: Callable[[str], None]):
        self.env = env
        self.link = link
        self.clock = clock
        self.camera = camera
        self.opts = opts
        self.log = log
        self.stats = LinkStats()
        self.events: list[tuple[float, str]] = []
        self.t0: float | None = None  # clock time of sim t = 0
        self.cam_period = 1.0 / env.cfg.camera.rate_hz
        self._next_cam = 0.0
        self._phase = Phase.IDLE
        self._holding_for_watchdog = False
        self.reason: str | None = None
        self.behind = False

    def _event(self, t: float, text: str) -> None:
        self.events.append((t, text))
        self.log(f"{t:8.3f} s  {text}")

    def step(self, t: float, state, frame) -> ForkCommand:
        clock, link, opts = self.clock, self.link, self.opts
        if self.t0 is None:
            # the render thread exists by now and keeps the normal priority
            prio = "raised" if raise_loop_priority() else f"normal (nice {LOOP_NICE} not permitted)"
            self.t0 = clock.now() - t
            self._event(t, f"paced to the clock from here (rate factor {clock.rate_factor:g}, loop priority {prio})")
        target = self.t0 + t
        clock.sleep_until(target, link.fileno(), link.poll)  # commands stamped as they arrive
        now = clock.now()
        lag = now - target
        if lag > opts.max_lag_s and self.stats.armed_at is None:
            # nothing moves before the controller has armed the truck: start the clock again
            self.t0 += lag
            self.stats.slips += 1
            lag = 0.0
        self.stats.lags_s.append(lag)
        if lag > opts.max_lag_s and not self.behind:
            self.behind = True
            return self._end(t, Phase.HALTED, f"truck-sim cannot keep up: tick {lag * 1000:.0f} ms late "
                             f"(limit {opts.max_lag_s * 1000:.0f} ms)")
        if state is not None and link.send_state(state) is not None:
            self.stats.states_sent += 1
        if self.camera is not None and t + 1e-9 >= self._next_cam:
            self.camera.capture(self.env.physics.data, clock.ns())
            self._next_cam += self.cam_period
        cmd = link.poll()
        sp = link.setpoint(self.env.physics.tilt())
        wd = link.watchdog
        if cmd is not None and self.stats.first_command_at is None:
            self.stats.first_command_at = now
            self._event(t, f"first valid command from {link.reply_to[0]}:{link.reply_to[1]}")
        if wd.armed and self.stats.armed_at is None:
            self.stats.armed_at = now
            self._event(t, "watchdog armed (stop command received)")
        tripped_now = wd.tripped_at is not None and not wd.armed
        if tripped_now and not self._holding_for_watchdog:
            self._holding_for_watchdog = True
            ph = self.env.physics
            self.stats.trips.append(_Trip(wd.last_valid, wd.tripped_at, now, t, ph.fork_height(), ph.chassis_x()))
            self._event(t, f"watchdog tripped: {wd.reason(now)}; lift and drive stopped, tilt held")
        elif not tripped_now and self._holding_for_watchdog:
            self._holding_for_watchdog = False
            self._event(t, "watchdog re-armed")
        if cmd is not None:
            phase = to_control_phase(cmd.phase)
            if phase is not self._phase:
                self._event(t, f"controller phase {phase.value}")
                self._phase = phase
            if phase is Phase.DONE:
                return self._end(t, Phase.DONE, None, sp.tilt_reference)
            if phase is Phase.HALTED:
                return self._end(t, Phase.HALTED, "the controller halted (its reason is in its own log)", sp.tilt_reference)
        if self.stats.first_command_at is None and now - self.t0 > opts.connect_timeout_s:
            return self._end(t, Phase.HALTED, f"no valid command from a controller within {opts.connect_timeout_s:.0f} s")
        if wd.last_valid is not None and now - wd.last_valid > opts.link_lost_s:
            return self._end(t, Phase.HALTED, f"link lost: no valid command for {now - wd.last_valid:.1f} s")
        return ForkCommand(lift_velocity=sp.lift_velocity, tilt_reference=sp.tilt_reference,
                           drive_velocity=sp.drive_velocity, phase=self._phase)

    def _end(self, t: float, phase: Phase, reason: str | None, tilt: float | None = None) -> ForkCommand:
        if reason is not None:
            self.reason = reason if self.reason is None else self.reason
            self._event(t, f"episode ends: {reason}")
        else:
            self._event(t, "episode ends: the controller is done")
        held = self.env.physics.tilt() if tilt is None else tilt
        return ForkCommand.hold(held, phase, self.reason)


def _check_faults(cfg: Config) -> None:
    f = cfg.sim.faults
    if f.camera_dropout_s is not None or f.camera_freeze_s is not None or f.camera_latency_s != 0.0:
        raise ConfigError(["sim.faults.camera_*: truck-sim publishes its own camera frames and does not apply "
                           "them; leave them unset (inject faults between the processes instead)"])


def run_truck_sim(cfg: Config, scenario: str, opts: TruckSimOptions, overrides=(),
                  log: Callable[[str], None] | None = None) -> TruckSimResult:
    """Run ``scenario`` as a truck on the link until the episode ends; write
    ``opts.out/results.json`` and the effective config. ``cfg``: the base config
    (the scenario's overrides, then ``overrides``, go on top)."""
    from ..experiments.estimates import EstimateLog
    from ..experiments.runner import summarize
    from ..sim import UnloadEnv, get_scenario, run_episode
    from .zenoh_io import ZENOH_ERRORS, open_session

    log = log or (lambda s: print(f"truck-sim: {s}", file=sys.stderr, flush=True))
    sc = get_scenario(scenario)
    env = UnloadEnv(cfg, sc, overrides=overrides, seed=opts.seed, camera=False)
    cfg = env.cfg
    _check_faults(cfg)
    clock = ScaledClock(opts.rate_factor)
    timeout = opts.command_timeout_s if opts.command_timeout_s is not None else cfg.link.command_timeout_s
    try:
        host, _ = parse_address(opts.bind)
        link = CommandLink(opts.bind, peer=opts.peer, timeout_s=timeout, clock_ns=clock.ns)
    except (ValueError, OSError) as exc:  # an address that does not parse or resolve, a port in use
        raise SetupError(f"cannot listen on {opts.bind}: {exc}") from None
    listen = opts.zenoh_listen or [f"tcp/{host}:{cfg.link.zenoh_port}"]
    try:
        session = open_session(listen=listen)
    except ZENOH_ERRORS as exc:
        link.close()
        raise SetupError(f"zenoh cannot listen on {', '.join(listen)}: {exc}") from None
    camera = None
    try:
        camera = CameraPublisher(env.physics.model, env.intrinsics, cfg.sim.camera, env.seed, session,
                                 cfg.link.domain_id, cfg.link.image_topic, cfg.link.info_topic,
                                 opts.depth_encoding, clock)
        log(f"{scenario}: link on udp/{link.address[0]}:{link.address[1]} (watchdog {timeout * 1000:.0f} ms), "
            f"camera {cfg.camera.width_px}x{cfg.camera.height_px} {opts.depth_encoding} at {cfg.camera.rate_hz:g} Hz "
            f"on zenoh {', '.join(listen)} ({camera.backend}), "
            f"{'real time' if opts.rate_factor == 1 else f'slow motion x{opts.rate_factor:g}'}")
        truck = LinkedTruck(env, link, clock, camera, opts, log)
        wall0 = time.perf_counter()
        log_ep = run_episode(env, truck, opts.connect_timeout_s + sc.max_duration_s, tail_s=opts.settle_s)
        wall = time.perf_counter() - wall0
    finally:
        if camera is not None:
            camera.close()
        link.close()
        session.close()
        env.close()
    log_ep.camera_backend, log_ep.camera_fallback_reason = camera.backend, camera.fallback_reason
    n = len(log_ep.t)
    nan = np.full(n, np.nan)
    no_estimates = EstimateLog(t=log_ep.t, relative_tilt=nan, height_offset=nan, valid=nan, elapsed_s=nan)
    rec = summarize(log_ep, no_estimates, "remote", scenario, wall, truck.events)
    if truck.reason is not None and rec.halt_reason is None:
        rec.halt_reason = truck.reason
    out = rec.to_json()
    out["episode"] = log_ep.summary()
    out["truck_sim"] = _link_report(truck, link, camera, clock, log_ep, opts)
    opts.out.mkdir(parents=True, exist_ok=True)
    path = opts.out / "results.json"
    path.write_text(json.dumps([out], indent=2) + "\n")
    (opts.out / f"{scenario}_remote.config.yaml").write_text(config_to_yaml(cfg))
    code = EXIT_BEHIND if truck.behind else 0
    log(f"outcome {rec.outcome}, drag {rec.drag_mm:.1f} mm{'; ' + rec.halt_reason if rec.halt_reason else ''}; "
        f"wrote {path}")
    return TruckSimResult(out, code, path)


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)) * 1000.0, 2) if values else None


def _link_report(truck: LinkedTruck, link: CommandLink, camera: CameraPublisher, clock: ScaledClock, log_ep,
                 opts: TruckSimOptions) -> dict:
    lags = truck.stats.lags_s
    for trip in truck.stats.trips:
        trip.settle(log_ep)
    paced = log_ep.t[: len(lags)]
    span_sim = float(paced[-1] - paced[0]) if len(lags) > 1 else 0.0
    return {
        "rate_factor": clock.rate_factor,
        "sim_t0_clock_s": truck.t0,  # truck clock (scaled time.monotonic) at sim t = 0
        "tick_lag_ms": {"median": _pct(lags, 50), "p99": _pct(lags, 99), "max": _pct(lags, 100)},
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
        "camera": {
            "published": camera.published,
            "skipped_busy": camera.skipped,
            "latency_ms": {"median": _pct(camera.latency_s, 50), "p99": _pct(camera.latency_s, 99),
                           "max": _pct(camera.latency_s, 100)},
            "encoding": opts.depth_encoding,
        },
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
