"""Timing of the truck link: the 50 Hz exchange over loopback between two OS processes.

A fake truck (a child process, ``--role truck``) sends a ``TruckState`` every 20 ms on its own
timer and integrates the lift, tilt and drive it is allowed to apply; a fake controller (this
process) answers every state with a command at once, after the start-up handshake (stop
commands until the truck reports itself armed). The truck measures, on the machine's
monotonic clock (shared by both processes):

- the command period: time between the arrivals of consecutive commands (50 Hz: 20 ms);
- the state-to-command latency: from sending a state to receiving the command the
  controller sent after reading it (network both ways plus the controller's turnaround).

    .venv/bin/python bench/link.py [--seconds 60] [--load-procs N] [--track-hz 30 [--tracking thread|process|both]]

``--load-procs N`` runs N busy-looping processes alongside (other work on the machine).
``--track-hz 30`` runs the real tracker in the controller's process as ``palletrack run``
does, at 30 Hz on synthetic frames (``bench/tracking_load.py``): in a worker thread (sharing
the GIL with the 50 Hz loop) or in a spawn-started worker process with the frames in shared
memory; ``both`` measures one after the other. Prints a summary; the last line is one JSON
object (with ``--track-hz``, one entry per run under ``runs``).
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import select
import signal
import subprocess
import sys
import time

import numpy as np

from palletrack import control
from palletrack.deploy.clock import raise_loop_priority
from palletrack.kinematics import ForkState
from palletrack.link import CommandLink, TruckLink, TruckStatus

PERIOD = 0.02
TILT_TAU = 0.4  # s, first-order lag of the fake tilt
LOCALHOST = "127.0.0.1"


# --- the fake truck (child process) ---------------------------------------------------------
def run_truck(port: int, seconds: float, timeout_s: float, priority: bool = True) -> dict:
    """A 50 Hz fake truck on ``port`` until ``seconds`` pass or SIGTERM; returns its report."""
    prio = priority and raise_loop_priority()  # as truck-sim's loop
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    link = CommandLink((LOCALHOST, port), timeout_s=timeout_s, rcvbuf_bytes=4 << 20)
    print(f"PORT {link.address[1]}", flush=True)
    h, tilt, odometry = 1.0, 0.0, 0.0
    state_sent_ns: list[int] = []
    commands: list[tuple[float, int]] = []  # (receive time s, command's sender_ns)
    batched = overruns = 0
    moved = ever_armed = False
    t0 = time.monotonic()
    next_tick = t0 + PERIOD
    while not stopping and time.monotonic() < t0 + seconds:
        ready, _, _ = select.select([link], [], [], max(0.0, next_tick - time.monotonic()))
        if ready:
            before = link.receiver.accepted
            link.poll()
            n = link.receiver.accepted - before
            if n:
                commands.append((link.watchdog.last_valid, link.gate.command.sender_ns))
                batched += n - 1
        now = time.monotonic()
        if now < next_tick:
            continue
        sp = link.setpoint(tilt)
        moved |= not sp.holding
        ever_armed |= not link.tripped()
        h += sp.lift_velocity * PERIOD
        odometry += sp.drive_velocity * PERIOD
        tilt += (sp.tilt_reference - tilt) * PERIOD / TILT_TAU
        msg = link.send_state(ForkState(reach=0.0, fork_height=h, tilt=tilt, limit_switch=True, odometry=odometry))
        if msg is not None:
            state_sent_ns.append(msg.sender_ns)
        next_tick += PERIOD
        if next_tick < now:  # missed whole ticks: keep the phase, count them
            missed = math.ceil((now - next_tick) / PERIOD)
            overruns += missed
            next_tick += missed * PERIOD
    time.sleep(0.05)
    link.poll()  # the last packets in flight
    report = {
        "role": "truck",
        "loop_priority_raised": prio,
        "states_sent": len(state_sent_ns),
        "commands_accepted": link.receiver.accepted,
        "commands_lost": link.receiver.lost,
        "batched": batched,
        "tick_overruns": overruns,
        "rejected": dict(link.rejected),
        "kernel_drops": socket_drops(link.address[1]),
        "watchdog_trips": link.watchdog.trips,
        "ever_armed": ever_armed,
        "moved": moved,
        "fork_height_change_m": h - 1.0,
        **timing(state_sent_ns, commands),
    }
    link.close()
    return report


def socket_drops(port: int) -> int | None:
    """The kernel's drop count for our UDP socket (``/proc/net/udp``), None if unknown."""
    try:
        lines = open("/proc/net/udp").read().splitlines()[1:]
    except OSError:
        return None
    for line in lines:
        cols = line.split()
        if int(cols[1].split(":")[1], 16) == port:
            return int(cols[-1])
    return None


def stats_ms(values_s) -> dict:
    if len(values_s) == 0:
        return {"n": 0}
    a = np.asarray(values_s) * 1e3
    return {
        "n": int(a.size),
        "median": round(float(np.median(a)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "max": round(float(a.max()), 3),
        "min": round(float(a.min()), 3),
    }


def timing(state_sent_ns: list[int], commands: list[tuple[float, int]]) -> dict:
    """Command periods and state-to-command latencies from the truck's records."""
    rx = [t for t, _ in commands]
    periods = np.diff(rx) if len(rx) > 1 else np.array([])
    latencies = []
    for t_rx, cmd_ns in commands:
        k = bisect.bisect_right(state_sent_ns, cmd_ns) - 1  # the newest state sent before the command
        if k >= 0:
            latencies.append(t_rx - state_sent_ns[k] * 1e-9)
    return {
        "command_period_ms": stats_ms(periods),
        "command_jitter_ms": stats_ms(np.abs(periods - PERIOD)),
        "periods_over_40ms": int((periods > 0.040).sum()),
        "state_to_command_ms": stats_ms(latencies),
    }


def spawn_truck(seconds: float, timeout_s: float = 0.2, priority: bool = True) -> tuple[subprocess.Popen, tuple[str, int]]:
    """Start the fake truck as a child process; returns it and its address."""
    proc = subprocess.Popen(
        [sys.executable, os.path.abspath(__file__), "--role", "truck", "--seconds", str(seconds),
         "--timeout", str(timeout_s), *([] if priority else ["--no-priority"])],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    first = proc.stdout.readline().split()
    if len(first) != 2 or first[0] != "PORT":
        proc.kill()
        raise RuntimeError(f"the fake truck did not start: {first}")
    return proc, (LOCALHOST, int(first[1]))


def truck_report(proc: subprocess.Popen, timeout: float) -> tuple[int, dict | None]:
    """The fake truck's exit code and its report (``None`` if it crashed)."""
    out, _ = proc.communicate(timeout=timeout)
    lines = out.strip().splitlines()
    if proc.returncode != 0 or not lines:
        return proc.returncode, None
    return proc.returncode, json.loads(lines[-1])


# --- the fake controller ---------------------------------------------------------------------
class FakeController:
    """Answers every state at once: stop commands until the truck is armed, then a gentle lift
    oscillation with a tilt sweep (bounded, so the fake truck stays in range)."""

    def __init__(self, truck: tuple[str, int]):
        self.link = TruckLink(truck, bind=(LOCALHOST, 0))
        self.sent = 0
        self.turnaround: list[float] = []  # state receipt to command sent (s)
        self.armed_after: int | None = None  # states seen before the truck was armed
        self.states = 0
        self.rearms = 0
        self.priority_raised = False

    def command(self, t: float) -> control.ForkCommand:
        return control.ForkCommand(
            lift_velocity=0.05 * math.cos(2 * math.pi * t / 4.0),
            tilt_reference=0.03 * math.sin(2 * math.pi * t / 6.0),
            drive_velocity=0.0,
            phase=control.Phase.LOWERING,
        )

    def send_stop(self) -> None:
        self.link.send_command(control.ForkCommand.hold(0.0, control.Phase.IDLE), stop=True)
        self.sent += 1

    def run(self, should_stop=lambda: False, idle_exit_s: float = 0.5, priority: bool = False) -> None:
        """Until ``should_stop()`` or no state for ``idle_exit_s`` once states have come;
        ``priority``: raise this thread's priority first, as ``palletrack run``'s loop."""
        self.priority_raised = priority and raise_loop_priority()
        try:
            self._loop(should_stop, idle_exit_s)
        finally:
            if self.priority_raised:
                raise_loop_priority(0)  # threads and processes started later get the normal priority

    def _loop(self, should_stop, idle_exit_s: float) -> None:
        t0 = time.monotonic()
        last_state = None
        self.send_stop()  # tells the truck where we are, and arms it
        while not should_stop():
            select.select([self.link], [], [], 0.05)
            for msg, t_rx in self.link.poll():
                self.states += 1
                last_state = t_rx
                if msg.status & TruckStatus.COMMAND_WATCHDOG_TRIPPED:
                    if self.armed_after is not None:
                        self.rearms += 1
                    self.send_stop()
                    continue
                if self.armed_after is None:
                    self.armed_after = self.states
                self.link.send_command(self.command(t_rx - t0))
                self.sent += 1
                self.turnaround.append(time.monotonic() - t_rx)
            now = time.monotonic()
            if last_state is None and now - t0 > 5.0:
                raise RuntimeError("no state from the fake truck in 5 s")
            if last_state is not None and now - last_state > idle_exit_s:
                return

    def close(self) -> None:
        self.link.close()


def start_load(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def stop_load(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        p.wait()


def measure(seconds: float, load_procs: int, timeout_s: float, tracking: str | None, track_hz: float, frames=None,
            priority: bool = True) -> dict:
    """One run of the exchange; ``tracking`` ("thread"/"process"/None): the tracker's load alongside."""
    load = start_load(load_procs)
    track = None
    try:
        if tracking is not None:
            from tracking_load import TrackingLoad

            track = TrackingLoad(*frames, track_hz, tracking).start()
        proc, address = spawn_truck(seconds, timeout_s, priority)
        ctrl = FakeController(address)
        try:
            ctrl.run(priority=priority)  # after the tracking load's thread exists: it keeps nice 0
        finally:
            ctrl.close()
        code, truck = truck_report(proc, timeout=10.0)
        if truck is None:
            raise RuntimeError(f"the fake truck exited with {code} and no report")
    finally:
        tracked = track.close() if track is not None else None
        stop_load(load)
    if tracked is not None:
        tracked["achieved_hz"] = round(tracked["updates"] / seconds, 1)
    return {
        "tracking": tracked,
        "loadavg_1min": round(os.getloadavg()[0], 2),
        "commands_sent": ctrl.sent,
        "controller_rejected": dict(ctrl.link.rejected),
        "controller_turnaround_ms": stats_ms(ctrl.turnaround),
        "armed_after_states": ctrl.armed_after,
        "truck_watchdog_rearms": ctrl.rearms,
        "controller_priority_raised": ctrl.priority_raised,
        **{k: v for k, v in truck.items() if k != "role"},
    }


def summary(name: str, r: dict) -> None:
    cp, lat, tr = r["command_period_ms"], r["state_to_command_ms"], r["tracking"]
    print(f"{name}: load {r['loadavg_1min']}; tracking: "
          + (f"{tr['where']}, {tr['achieved_hz']} Hz of {tr['rate_hz_asked']:g}, update ms {tr['update_ms']}" if tr else "none"))
    print(f"  states sent {r['states_sent']}, commands sent {r['commands_sent']}, accepted {r['commands_accepted']}")
    print(f"  command period ms: median {cp.get('median')}, p99 {cp.get('p99')}, max {cp.get('max')}, "
          f"over 40 ms: {r['periods_over_40ms']}")  # fmt: skip
    print(f"  state->command latency ms: median {lat.get('median')}, p99 {lat.get('p99')}, max {lat.get('max')}")
    print(f"  rejected: truck {r['rejected']}, controller {r['controller_rejected']}; "
          f"kernel drops {r['kernel_drops']}; watchdog trips {r['watchdog_trips']}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--load-procs", type=int, default=0, help="busy processes running alongside")
    ap.add_argument("--track-hz", type=float, default=0.0, help="the real tracker alongside at this rate (0: none)")
    ap.add_argument("--tracking", choices=["thread", "process", "both"], default="both",
                    help="with --track-hz: where the tracker runs (both: one run each, thread first)")
    ap.add_argument("--track-frames", type=int, default=16, help="synthetic frames of the tracked descent (cycled)")
    ap.add_argument("--role", choices=["controller", "truck"], default="controller", help=argparse.SUPPRESS)
    ap.add_argument("--timeout", type=float, default=0.2, help="the truck's command watchdog (s)")
    ap.add_argument("--no-priority", action="store_true",
                    help="leave both loops at normal priority (truck-sim and run raise theirs to nice -10 if allowed)")
    args = ap.parse_args()
    if args.role == "truck":
        print(json.dumps(run_truck(0, args.seconds, args.timeout, not args.no_priority)), flush=True)
        return

    result = {"bench": "link", "seconds": args.seconds, "load_procs": args.load_procs, "cpus": os.cpu_count(),
              "track_hz": args.track_hz, "loop_priority": not args.no_priority}
    print(f"{args.seconds:.0f} s at 50 Hz over loopback, {args.load_procs} busy processes, {os.cpu_count()} CPUs")
    if args.track_hz <= 0:
        r = measure(args.seconds, args.load_procs, args.timeout, None, 0.0, priority=not args.no_priority)
        summary("no tracking", r)
        result.update(r)
    else:
        from tracking_load import render_descent

        frames = render_descent(args.track_frames)
        runs = {}
        for where in (["thread", "process"] if args.tracking == "both" else [args.tracking]):
            runs[where] = measure(args.seconds, args.load_procs, args.timeout, where, args.track_hz, frames,
                                  priority=not args.no_priority)
            summary(f"tracking in a {where}", runs[where])
        result["runs"] = runs
    print(json.dumps(result))


if __name__ == "__main__":
    main()
