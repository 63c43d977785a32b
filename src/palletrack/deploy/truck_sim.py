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
   rendering (~100 ms here under load) never holds up the 50 Hz loop; with ``sensors:``
   listed, every depth camera of the list at its own rate on its own topic
   (:func:`~palletrack.deploy.sim_camera.make_publishers`; a LiDAR is refused).

The episode is :func:`palletrack.sim.run_episode`'s, with :class:`LinkedTruck` in the
controller's seat: it ends when the controller reports DONE or HALTED over the link, when
the link is lost, or at the scenario's time limit; then ``results.json`` is written from the
simulator's ground truth with the keys of ``palletrack simulate`` (the estimate columns are
empty: the estimates live in the controller's process), plus what happened on the link.

It cannot run faster than the machine allows: once the controller has armed the truck, a
tick that starts more than ``max_lag_s`` (0.5 s) late halts the episode ("cannot keep up")
and the command exits with status 3; before that, nothing moves and a late tick only
restarts the clock. Every tick's lateness and work are in ``results.json``.

Here: the options, the set-up and ``results.json``; the tick is :mod:`.linked_truck`, the
camera :mod:`.sim_camera`, the link's report and ``--check-speed`` :mod:`.truck_report`.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import Config, ConfigError, config_to_yaml
from ..link import CommandLink, parse_address
from .clock import ScaledClock
from .errors import SetupError
from .linked_truck import LinkedTruck
from .sim_camera import CameraPublisher, make_publishers
from .truck_report import link_report, measure_speed

__all__ = ["TruckSimOptions", "TruckSimResult", "run_truck_sim", "measure_speed", "EXIT_BEHIND"]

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


def _check_faults(cfg: Config) -> None:
    f = cfg.sim.faults
    problems = []
    if f.camera_dropout_s is not None or f.camera_freeze_s is not None or f.camera_latency_s != 0.0:
        problems.append("sim.faults.camera_*: truck-sim publishes its own camera frames and does not apply "
                        "them; leave them unset (inject faults between the processes instead)")
    timed = sorted(n for n, s in f.sensors.items() if s.dropout_s is not None or s.freeze_s is not None)
    if timed:  # a mount error (xyz_error_m, rpy_error_deg) is in the scene: that one applies
        problems.append(f"sim.faults.sensors.{{{', '.join(timed)}}}.dropout_s/freeze_s: truck-sim does not apply "
                        "them; leave them unset (inject faults between the processes instead)")
    if problems:
        raise ConfigError(problems)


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
    cameras: list[CameraPublisher] = []
    try:
        try:
            cameras = make_publishers(env, session, opts.depth_encoding, clock)
        except ValueError as exc:  # a LiDAR in sensors:
            raise SetupError(str(exc)) from None
        shown = ", ".join(f"{c.sensor} {c.intrinsics.width}x{c.intrinsics.height} at {1 / c.period:g} Hz on {c.image_topic}"
                          for c in cameras)
        log(f"{scenario}: link on udp/{link.address[0]}:{link.address[1]} (watchdog {timeout * 1000:.0f} ms), "
            f"{'camera' if len(cameras) == 1 else 'cameras'} {shown} ({opts.depth_encoding}) "
            f"on zenoh {', '.join(listen)} ({cameras[0].backend}), "
            f"{'real time' if opts.rate_factor == 1 else f'slow motion x{opts.rate_factor:g}'}")
        truck = LinkedTruck(env, link, clock, cameras, opts, log)
        wall0 = time.perf_counter()
        log_ep = run_episode(env, truck, opts.connect_timeout_s + sc.max_duration_s, tail_s=opts.settle_s)
        wall = time.perf_counter() - wall0
    finally:
        for camera in cameras:
            camera.close()
        link.close()
        session.close()
        env.close()
    log_ep.camera_backend, log_ep.camera_fallback_reason = cameras[0].backend, cameras[0].fallback_reason
    n = len(log_ep.t)
    nan = np.full(n, np.nan)
    no_estimates = EstimateLog(t=log_ep.t, relative_tilt=nan, height_offset=nan, valid=nan, elapsed_s=nan)
    rec = summarize(log_ep, no_estimates, "remote", scenario, wall, truck.events)
    if truck.reason is not None and rec.halt_reason is None:
        rec.halt_reason = truck.reason
    out = rec.to_json()
    out["episode"] = log_ep.summary()
    out["truck_sim"] = link_report(truck, link, cameras, clock, log_ep, opts)
    opts.out.mkdir(parents=True, exist_ok=True)
    path = opts.out / "results.json"
    path.write_text(json.dumps([out], indent=2) + "\n")
    (opts.out / f"{scenario}_remote.config.yaml").write_text(config_to_yaml(cfg))
    code = EXIT_BEHIND if truck.behind else 0
    log(f"outcome {rec.outcome}, drag {rec.drag_mm:.1f} mm{'; ' + rec.halt_reason if rec.halt_reason else ''}; "
        f"wrote {path}")
    return TruckSimResult(out, code, path)

