"""Both deployment processes on one machine, over loopback: for tests and measurements.

``python -m palletrack.deploy.loopback SCENARIO [options]`` starts ``palletrack truck-sim``,
waits until it paces, starts ``palletrack run`` against it (through the fault-injecting
:mod:`.proxy` when asked), waits for both, and prints one JSON line: both exit codes, the
truck's record (outcome, drag, link and real-time figures) and the controller's summary.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from .proxy import Faults, UdpProxy

__all__ = ["Proc", "Pair", "free_port", "start_pair"]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (UDP or TCP)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A ``palletrack`` subcommand in its own process; its output lines collected as they come."""

    def __init__(self, args: list[str]):
        env = dict(os.environ, MPLBACKEND="Agg", OMP_WAIT_POLICY="PASSIVE", PYTHONUNBUFFERED="1")
        self.args = args
        # a process group of its own (with its workers), as a command started from a terminal
        self.p = subprocess.Popen([sys.executable, "-m", "palletrack.cli", *args], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
        self.err: list[str] = []
        self.out: list[str] = []
        self._threads = [threading.Thread(target=self._pump, args=(self.p.stderr, self.err), daemon=True),
                         threading.Thread(target=self._pump, args=(self.p.stdout, self.out), daemon=True)]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(stream, into: list[str]) -> None:
        for line in stream:
            into.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout: float) -> str:
        """The first stderr line matching ``pattern``; ``TimeoutError`` with the log if none comes."""
        t_end = time.monotonic() + timeout
        rx = re.compile(pattern)
        seen = 0
        while time.monotonic() < t_end:
            lines = list(self.err)
            for line in lines[seen:]:
                if rx.search(line):
                    return line
            seen = len(lines)
            if self.p.poll() is not None:
                break
            time.sleep(0.05)
        raise TimeoutError(f"no line matching {pattern!r} from {self.args[0]} within {timeout} s:\n{self.log()}")

    def wait(self, timeout: float) -> int:
        try:
            rc = self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            raise TimeoutError(f"{self.args[0]} did not end within {timeout} s:\n{self.log()}") from None
        for t in self._threads:
            t.join(timeout=5)
        return rc

    def log(self, lines: int = 40) -> str:
        return "\n".join(self.err[-lines:] + self.out[-3:])

    def ctrl_c(self) -> None:
        """SIGINT to its whole process group, as Ctrl-C in its terminal."""
        os.killpg(self.p.pid, signal.SIGINT)

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()


@dataclass
class Pair:
    truck: Proc
    run: Proc | None
    out: Path
    proxy: UdpProxy | None = None

    def results(self) -> dict:
        return json.loads((self.out / "results.json").read_text())[0]

    def run_summary(self) -> dict:
        """The last line ``palletrack run`` printed (JSON)."""
        return json.loads(self.run.out[-1])

    def close(self) -> None:
        for p in (self.run, self.truck):
            if p is not None:
                p.kill()
        if self.proxy is not None:
            self.proxy.close()

    def logs(self) -> str:
        run = self.run.log() if self.run is not None else ""
        return f"--- run:\n{run}\n--- truck-sim:\n{self.truck.log()}"


def start_pair(scenario: str, out: Path, truck_args=(), run_args=(), faults: Faults | None = None, seed: int = 0,
               start_timeout_s: float = 120.0) -> Pair:
    """``truck-sim SCENARIO`` on free loopback ports, then (once it paces) ``run`` against it,
    through a :class:`~.proxy.UdpProxy` with ``faults`` if given (``Faults()``: a proxy that
    forwards faithfully, for :meth:`UdpProxy.outage`)."""
    udp, tcp = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    truck = Proc(["truck-sim", scenario, "--bind", f"127.0.0.1:{udp}", "--zenoh-listen", f"tcp/127.0.0.1:{tcp}",
                  "--out", str(out), *truck_args])
    pair = Pair(truck, None, out)
    try:
        truck.wait_for("paced to the clock", start_timeout_s)
        port = udp
        if faults is not None:
            pair.proxy = UdpProxy("127.0.0.1:0", f"127.0.0.1:{udp}", faults, seed).start()
            port = pair.proxy.address[1]
        pair.run = Proc(["run", "--truck", f"127.0.0.1:{port}", "--camera", "zenoh", "--zenoh-connect",
                         f"tcp/127.0.0.1:{tcp}", *run_args])
    except BaseException:
        pair.close()
        raise
    return pair


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m palletrack.deploy.loopback", description=__doc__.splitlines()[0])
    p.add_argument("scenario")
    p.add_argument("--out", type=Path, default=Path("out/loopback"))
    p.add_argument("--truck-arg", action="append", default=[], help="passed to truck-sim (repeat; --truck-arg=--seed=3)")
    p.add_argument("--run-arg", action="append", default=[], help="passed to run (repeat)")
    p.add_argument("--drop", type=float, default=None, help="through a proxy: drop probability, and the rest:")
    p.add_argument("--duplicate", type=float, default=0.0)
    p.add_argument("--reorder", type=float, default=0.0)
    p.add_argument("--delay-ms", type=float, default=0.0)
    p.add_argument("--jitter-ms", type=float, default=0.0)
    p.add_argument("--kill-after-lowering-s", type=float, default=None, help="SIGKILL run this long after it starts lowering")
    p.add_argument("--outage-after-lowering-s", type=float, default=None,
                   help="through a proxy: forward nothing for --outage-s, this long after run starts lowering")
    p.add_argument("--outage-s", type=float, default=1.0)
    a = p.parse_args(argv)
    faults = None
    if a.drop is not None:
        faults = Faults(a.drop, a.duplicate, a.reorder, a.delay_ms / 1000.0, a.jitter_ms / 1000.0)
    elif a.outage_after_lowering_s is not None:
        faults = Faults()
    pair = start_pair(a.scenario, a.out, a.truck_arg, a.run_arg, faults)
    try:
        t_kill = None
        if a.kill_after_lowering_s is not None:
            pair.run.wait_for(r"\blowering\b", 120)
            time.sleep(a.kill_after_lowering_s)
            t_kill = time.monotonic()
            pair.run.p.kill()
        if a.outage_after_lowering_s is not None:
            pair.run.wait_for(r"\blowering\b", 120)
            time.sleep(a.outage_after_lowering_s)
            pair.proxy.outage(a.outage_s)
        rc_run = pair.run.wait(1200)
        rc_truck = pair.truck.wait(120)
        summary = None if t_kill is not None else pair.run_summary()
        report = {"scenario": a.scenario, "run_exit": rc_run, "truck_sim_exit": rc_truck, "killed_at_s": t_kill,
                  "truck": pair.results(), "run": summary, "proxy": dict(pair.proxy.counts) if pair.proxy else None}
        print(json.dumps(report))
    finally:
        pair.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
