"""``palletrack run``: the on-truck process -- the controller on the link, the camera, tracking.

Loop, every 20 ms on the controller's monotonic clock (:class:`~.clock.ScaledClock`):
read the states that arrived (each stamped on receipt by :class:`~palletrack.link.TruckLink`),
take the newest camera frame (stamped by its source), step the controller, send its command.
Tracking runs in a worker process (:mod:`.tracking_process`; ``tracking="thread"``: a worker
thread, :class:`~palletrack.control.ThreadedRunner`); the loop never waits for it.

Start-up follows the protocol: stop commands (phase idle) at 50 Hz until a state arrives
without ``COMMAND_WATCHDOG_TRIPPED`` (the truck is armed) and the camera has delivered a
frame with matching intrinsics; only then does the controller run. Any status bit in a
state halts it (:meth:`~palletrack.control.UnloadController.halt`). SIGINT/SIGTERM halt it
too; either way a few stop commands go out before the process exits.

Exit status: 0 when the controller reports DONE; 1 on a halt (the reason on stderr and in
the last line, JSON); 2 when it could not start (no truck, no camera, a camera that does not
match the config); 128 + signal number after SIGINT/SIGTERM.
"""

from __future__ import annotations

import json
import math
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import Config
from ..control import ForkCommand, Phase, ThreadedRunner, make_controller
from ..kinematics import make_camera, make_kinematics
from ..link import TruckLink, TruckStatus, parse_address, to_fork_state
from ..tracking import make_config_tracker
from .camera import CameraMismatch, ClockOffset, DepthSource, parse_camera_spec
from .clock import LOOP_NICE, ScaledClock, raise_loop_priority
from .errors import SetupError

__all__ = ["RunOptions", "run_on_truck", "EXIT_DONE", "EXIT_HALTED", "EXIT_STARTUP"]

EXIT_DONE, EXIT_HALTED, EXIT_STARTUP = 0, 1, 2
PERIOD_S = 0.02  # 50 Hz, the link's rate
_STOPS_AT_EXIT = 5  # stop commands sent before exiting (100 ms at 50 Hz)


@dataclass
class RunOptions:
    truck: str
    camera: str = "zenoh"
    controller: str = "proposed"
    zenoh_connect: list[str] | None = None  # None: tcp/<truck host>:<link.zenoh_port>
    stamp: str = "receive"  # frame stamps: "receive" or "truck" (header on the truck's clock + offset)
    rate_factor: float = 1.0
    connect_timeout_s: float = 30.0
    linger_s: float = 0.5  # after DONE/HALTED: keep sending stop commands this long
    record: Path | None = None  # write the run as a ROS 2 bag here (:mod:`.run_record`)
    tracking: str = "process"  # "process" (:mod:`.tracking_process`) or "thread" (ThreadedRunner)


class _Signals:
    def __init__(self):
        self.received: int | None = None
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._on)
        return self

    def _on(self, signum, frame) -> None:
        self.received = signum

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _status_text(status: TruckStatus) -> str:
    return "|".join(b.name for b in TruckStatus if b & status)


def open_source(cfg: Config, opts: RunOptions, clock: ScaledClock, offset: ClockOffset):
    """The camera source ``opts.camera`` (with ``sensors:`` listed, every sensor's, bundled:
    :mod:`.sensor_sources`) and what has to be closed with it."""
    kind, topic = parse_camera_spec(opts.camera, cfg.link.image_topic)
    expected = make_camera(cfg)
    if kind == "azure-kinect" and not cfg.sensors:
        from .camera import AzureKinectSource

        return AzureKinectSource(expected, clock.now, fps=cfg.camera.rate_hz), None
    from .camera import ZenohDepthSource, info_topic_beside
    from .zenoh_io import open_session

    def zenoh_source(session, image, info, intrinsics, sensor=None):
        return ZenohDepthSource(session, image, info, cfg.link.domain_id, intrinsics, clock.now, stamp=opts.stamp,
                                clock_offset=offset, sensor=sensor)

    if cfg.sensors:
        from .sensor_sources import check_sensor_sources, open_sensor_sources

        check_sensor_sources(cfg, opts.camera)  # before connecting
    host, _ = parse_address(opts.truck)
    connect = opts.zenoh_connect or [f"tcp/{host}:{cfg.link.zenoh_port}"]
    session = open_session(connect=connect)
    if cfg.sensors:
        try:
            return open_sensor_sources(cfg, session, zenoh_source, clock.now), session
        except BaseException:
            session.close()
            raise
    info = cfg.link.info_topic if topic == cfg.link.image_topic else info_topic_beside(topic)
    return zenoh_source(session, topic, info, expected), session


def run_on_truck(cfg: Config, opts: RunOptions, log: Callable[[str], None] | None = None) -> int:
    """Run the unloading on the truck at ``opts.truck``; returns the exit status."""
    log = log or (lambda s: print(f"palletrack run: {s}", file=sys.stderr, flush=True))
    clock = ScaledClock(opts.rate_factor)
    offset = ClockOffset()
    try:
        link = TruckLink(opts.truck, resync_after_s=cfg.controller.stale_timeout_s, clock_ns=clock.ns)
    except ValueError as exc:  # an address that does not parse or resolve
        raise SetupError(str(exc)) from None
    source, session = None, None
    ctl = recorder = None
    try:
        try:
            source, session = open_source(cfg, opts, clock, offset)
        except CameraMismatch as exc:
            raise SetupError(str(exc)) from None
        # everything slow is made before the truck is armed: once it is, a gap of 200 ms
        # between commands trips its watchdog
        if opts.tracking == "process":
            from .tracking_process import ProcessRunner

            runner = ProcessRunner(cfg, clock=clock.now)
            tracker = runner.tracker
        else:
            tracker = make_config_tracker(cfg)
            runner = ThreadedRunner(tracker, clock=clock.now)
        kin = make_kinematics(cfg)
        ctl = make_controller(cfg, opts.controller, tracker=tracker, kinematics=kin, runner=runner)
        if opts.record is not None:
            from .run_record import RunRecorder

            recorder = RunRecorder(opts.record, cfg, ctl, clock.now())
            log(f"recording to {opts.record}")
        with _Signals() as signals:
            tilt = _arm(link, source, offset, clock, opts, signals, log)
            if signals.received is not None:
                return _stop_and_exit(link, clock, ForkCommand.hold(tilt, Phase.IDLE), signals.received, log)
            if recorder is not None:
                recorder.use_intrinsics(source.intrinsics)  # the source's own (they match the config's)
            return _control(ctl, link, source, offset, clock, opts, signals, log, recorder)
    except SetupError as exc:
        log(f"cannot start: {exc}")
        _final_line({"outcome": "not started", "reason": str(exc)})
        return EXIT_STARTUP
    finally:
        if ctl is not None:
            ctl.close()
        if recorder is not None:
            _close_recorder(recorder, log)
        if source is not None:
            source.close()
        if session is not None:
            session.close()
        link.close()


def _arm(link: TruckLink, source: DepthSource, offset: ClockOffset, clock: ScaledClock, opts: RunOptions,
         signals: _Signals, log) -> float:
    """Stop commands at 50 Hz until the truck reports itself armed and a frame has arrived;
    returns the truck's tilt."""
    t0 = clock.now()
    tilt, armed, frame_seen, faults = 0.0, False, False, None
    next_t = t0
    while True:
        if signals.received is not None:
            return tilt
        link.send_command(ForkCommand.hold(tilt, Phase.IDLE), stop=True)
        for msg, rx in link.poll():
            offset.add(msg.sender_ns * 1e-9, rx)
            tilt = msg.tilt
            armed = not (msg.status & TruckStatus.COMMAND_WATCHDOG_TRIPPED)
            other = msg.status & ~TruckStatus.COMMAND_WATCHDOG_TRIPPED
            faults = _status_text(TruckStatus(other)) if other else None
        try:
            frame_seen = frame_seen or source.latest() is not None
        except CameraMismatch as exc:
            raise SetupError(str(exc)) from None
        if armed and faults is None and frame_seen:
            log(f"truck armed at {link.truck[0]}:{link.truck[1]}, camera {source.name} "
                f"{source.intrinsics.width}x{source.intrinsics.height} delivering; starting")
            return tilt
        if clock.now() - t0 > opts.connect_timeout_s:
            missing = []
            if link.receiver.accepted == 0:
                missing.append(f"no valid truck state from {link.truck[0]}:{link.truck[1]}"
                               f"{f' (rejected: {dict(link.rejected)})' if link.rejected else ''}")
            elif not armed:
                missing.append("the truck stays COMMAND_WATCHDOG_TRIPPED despite stop commands")
            if faults:
                missing.append(f"the truck reports {faults}")
            if not frame_seen:
                silent = getattr(source, "waiting_for", None)  # several sensors: those that sent nothing
                who = f"sensor {', '.join(silent)} of {source.name}" if silent else source.name
                missing.append(f"no depth frame from {who} ({source.stats()})")
            raise SetupError(f"after {opts.connect_timeout_s:.0f} s: " + "; ".join(missing))
        next_t += PERIOD_S
        clock.sleep_until(next_t)


def _close_recorder(recorder, log) -> None:
    try:
        recorder.close()
        log(f"recorded {recorder.ticks} ticks to {recorder.path}")
    except RuntimeError as exc:  # the run's outcome stands; the bag is incomplete
        log(str(exc))


class _EstimateCounts:
    """The estimates the controller received over the run (the ``tracking`` part of the
    summary): how many, how many invalid, where the load check judged them, and how many
    valid ones were fits of the pallet's own surfaces (the load moved on it)."""

    def __init__(self):
        self.estimates = self.invalid = self.load_judged = self.pallet_surfaces = 0
        self.max_load_shift = 0.0

    def add(self, info) -> None:
        for e in info.estimates if info is not None else ():
            self.estimates += 1
            self.invalid += not e.valid
            self.pallet_surfaces += e.valid and e.surfaces == "pallet"
            if math.isfinite(e.load_shift):
                self.load_judged += 1
                self.max_load_shift = max(self.max_load_shift, abs(e.load_shift))

    def summary(self) -> dict:
        return {"estimates": self.estimates, "invalid": self.invalid, "load_check_judged": self.load_judged,
                "max_load_shift_deg": round(math.degrees(self.max_load_shift), 3) if self.load_judged else None,
                "pallet_surface_estimates": self.pallet_surfaces}


def _control(ctl, link: TruckLink, source: DepthSource, offset: ClockOffset, clock: ScaledClock,
             opts: RunOptions, signals: _Signals, log, recorder=None) -> int:
    # the workers (tracking, zenoh's decoding) exist by now and keep the normal priority
    if not raise_loop_priority():
        log(f"could not raise the control loop's priority (nice {LOOP_NICE}): it runs at normal priority")
    periods, compute = [], []
    counts = _EstimateCounts()
    n_events = 0
    first_pair = None  # (sender, receive) of the first state, to check the clocks' rates agree
    rate_checked = False
    next_t = t_start = clock.now()
    last_start = None
    pending: list = []  # states read (and stamped) while waiting for the next tick
    cmd = None
    while True:
        start = clock.now()
        if last_start is not None:
            periods.append(start - last_start)
        last_start = start
        newest = None
        halt_reason = None
        if signals.received is not None:
            halt_reason = f"{signal.Signals(signals.received).name} received"
        arrived, pending[:] = pending + link.poll(), []
        for msg, rx in arrived:  # the controller steps on the newest; every one is checked for faults
            offset.add(msg.sender_ns * 1e-9, rx)
            newest = (msg, rx)
            first_pair = first_pair or (msg.sender_ns * 1e-9, rx)
            if msg.status and halt_reason is None:
                halt_reason = f"truck reports {_status_text(msg.status)}"
        state = None
        if newest is not None:
            msg, rx = newest
            if not msg.status:
                state = to_fork_state(msg, rx)
            if not rate_checked and rx - first_pair[1] > 2.0:
                rate_checked = True
                ratio = (msg.sender_ns * 1e-9 - first_pair[0]) / (rx - first_pair[1])
                if abs(ratio - 1.0) > 0.2:
                    halt_reason = halt_reason or (f"the truck's clock runs at {ratio:.2f}x ours: both processes "
                                                  "need the same --rate-factor")
        frame = None
        try:
            frame = source.latest()
        except CameraMismatch as exc:
            halt_reason = halt_reason or str(exc)
        now = clock.now()  # after the inputs were read: their receive stamps are not in the future
        if halt_reason is not None:
            cmd = ctl.halt(now, halt_reason)
        else:
            cmd = ctl.step(now, state, frame)
            counts.add(ctl.last_info)
        link.send_command(cmd)
        if recorder is not None:
            recorder.tick(now, [to_fork_state(m, rx) for m, rx in arrived], frame, cmd)
        compute.append(clock.now() - start)
        for t, text in ctl.events[n_events:]:
            log(f"{t - t_start:8.3f} s  {text}")
        n_events = len(ctl.events)
        if cmd.phase in (Phase.DONE, Phase.HALTED):
            break
        next_t += PERIOD_S
        if next_t < clock.now():  # overran: no burst of catch-up steps
            next_t = clock.now()
        clock.sleep_until(next_t, link.fileno(), lambda: pending.extend(link.poll()))
    _linger(link, clock, cmd, opts.linger_s)
    summary = {
        "outcome": cmd.phase.value,
        "reason": cmd.halt_reason,
        "events": [{"t": round(t - t_start, 3), "event": e} for t, e in ctl.events],
        "rejected_inputs": ctl.rejections,
        "link_rejected": dict(link.rejected),
        "states_lost": link.receiver.lost,
        "camera": source.stats(),
        "tracking_dropped": ctl.runner.dropped if ctl.runner is not None else 0,
        "tracking": counts.summary(),
        "period_ms": _stats(periods),
        "step_ms": _stats(compute),
        "clock_offset_s": offset.offset,
        "rate_factor": clock.rate_factor,
    }
    _final_line(summary)
    if signals.received is not None:
        return 128 + signals.received
    if cmd.phase is Phase.DONE:
        log("done")
        return EXIT_DONE
    log(f"halted: {cmd.halt_reason}")
    return EXIT_HALTED


def _linger(link: TruckLink, clock: ScaledClock, cmd: ForkCommand, seconds: float) -> None:
    n = max(_STOPS_AT_EXIT, int(round(seconds / PERIOD_S)))
    t = clock.now()
    for _ in range(n):
        link.send_command(cmd, stop=True)
        link.poll()
        t += PERIOD_S
        clock.sleep_until(t)


def _stop_and_exit(link: TruckLink, clock: ScaledClock, cmd: ForkCommand, signum: int, log) -> int:
    _linger(link, clock, cmd, 0.0)
    log(f"{signal.Signals(signum).name} received before the start: stop commands sent")
    _final_line({"outcome": "not started", "reason": f"{signal.Signals(signum).name} received"})
    return 128 + signum


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p99": None, "max": None}
    a = np.array(values) * 1000.0
    return {"median": round(float(np.median(a)), 2), "p99": round(float(np.percentile(a, 99)), 2),
            "max": round(float(a.max()), 2)}


def _final_line(summary: dict) -> None:
    print(json.dumps(summary), flush=True)
