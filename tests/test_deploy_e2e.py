"""End to end over loopback: ``palletrack truck-sim`` and ``palletrack run`` as two OS
processes, the UDP link between them (directly or through the fault-injecting proxy), the
depth camera over zenoh.

CI (``make test``) runs: paper-sim-1 completing, ``run`` killed with SIGKILL mid-descent,
a 1 s link outage, and paper-sim-1 through a lossy proxy. The other scenarios
(paper-sim-3 in slow motion, two Table II conditions, paper-sim-2 with no tilt control) are
``slow`` and run only with ``PALLETRACK_E2E_ALL=1`` (about 3 minutes more).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("zenoh")
pytest.importorskip("mujoco")

from palletrack.deploy.proxy import Faults, UdpProxy  # noqa: E402
from palletrack.experiments.records import RunRecord  # noqa: E402

ALL = os.environ.get("PALLETRACK_E2E_ALL") == "1"
needs_all = pytest.mark.skipif(not ALL, reason="set PALLETRACK_E2E_ALL=1 for the longer end-to-end runs")


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A palletrack subcommand in its own process; stderr lines collected as they come."""

    def __init__(self, args: list[str]):
        env = dict(os.environ, MPLBACKEND="Agg", OMP_WAIT_POLICY="PASSIVE", PYTHONUNBUFFERED="1")
        self.args = args
        self.p = subprocess.Popen([sys.executable, "-m", "palletrack.cli", *args], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, env=env)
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
        t_end = time.monotonic() + timeout
        rx = re.compile(pattern)
        while time.monotonic() < t_end:
            for line in list(self.err):
                if rx.search(line):
                    return line
            if self.p.poll() is not None:
                break
            time.sleep(0.05)
        raise AssertionError(f"no line matching {pattern!r} from {self.args[0]} within {timeout} s:\n{self.log()}")

    def wait(self, timeout: float) -> int:
        try:
            rc = self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            raise AssertionError(f"{self.args[0]} did not end within {timeout} s:\n{self.log()}") from None
        for t in self._threads:
            t.join(timeout=5)
        return rc

    def log(self) -> str:
        return "\n".join(self.err[-40:] + self.out[-3:])

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()


@dataclasses.dataclass
class Pair:
    truck: Proc
    run: Proc | None
    out: Path
    udp: int
    tcp: int

    def results(self) -> dict:
        return json.loads((self.out / "results.json").read_text())[0]

    def run_summary(self) -> dict:
        return json.loads(self.run.out[-1])


@pytest.fixture
def launch(tmp_path):
    procs: list[Proc] = []

    def start(scenario: str, truck_args=(), run_args=(), via=None, start_run=True) -> Pair:
        udp, tcp = _free_port(socket.SOCK_DGRAM), _free_port(socket.SOCK_STREAM)
        out = tmp_path / scenario
        truck = Proc(["truck-sim", scenario, "--bind", f"127.0.0.1:{udp}", "--zenoh-listen", f"tcp/127.0.0.1:{tcp}",
                      "--out", str(out), *truck_args])
        procs.append(truck)
        truck.wait_for("paced to the clock", 120)
        pair = Pair(truck, None, out, udp, tcp)
        if start_run:
            address = f"127.0.0.1:{via(udp) if via else udp}"
            pair.run = Proc(["run", "--truck", address, "--camera", "zenoh", "--zenoh-connect", f"tcp/127.0.0.1:{tcp}",
                             "--frame-stamp", "truck", *run_args])
            procs.append(pair.run)
        return pair

    yield start
    for p in procs:
        p.kill()


@pytest.fixture
def proxy():
    made: list[UdpProxy] = []

    def make(faults: Faults = Faults(), seed: int = 0):
        def via(truck_port: int) -> int:
            px = UdpProxy("127.0.0.1:0", f"127.0.0.1:{truck_port}", faults, seed).start()
            made.append(px)
            return px.address[1]

        return via, made

    yield make
    for px in made:
        px.close()


def _assert_completed(pair: Pair, run_timeout: float = 240.0) -> dict:
    rc_run = pair.run.wait(run_timeout)
    rc_truck = pair.truck.wait(60)
    assert rc_run == 0, pair.run.log() + "\n--- truck-sim:\n" + pair.truck.log()
    assert rc_truck == 0, pair.truck.log()
    res = pair.results()
    assert res["outcome"] == "completed", res["halt_reason"]
    assert res["drag_mm"] <= 5.0
    assert pair.run_summary()["outcome"] == "done"
    return res


@pytest.mark.slow
def test_paper_sim_1_completes_over_the_link(launch):
    pair = launch("paper-sim-1")
    res = _assert_completed(pair)
    # the keys of `palletrack simulate`'s records, from the truck's ground truth
    assert {f.name for f in dataclasses.fields(RunRecord)} <= set(res)
    assert res["episode"]["final_tip_clearance_m"] > 0.0  # the tips are out of the pallet
    ts = res["truck_sim"]
    assert ts["kept_up"] and ts["rate_factor"] == 1.0
    assert ts["watchdog_trips"] == [] and ts["rejected"] == {}
    assert ts["camera"]["published"] > 50
    summary = pair.run_summary()
    assert summary["link_rejected"] == {} and summary["states_lost"] == 0
    # a camera frame may come too late (render + transfer under load): rejected and counted, never used
    assert set(summary["rejected_inputs"]) <= {"camera frame"}, [e for e in summary["events"] if "rejected" in e["event"]]
    print([e for e in summary["events"] if "rejected" in e["event"]], summary["camera"], summary["period_ms"])


@pytest.mark.slow
def test_sigkill_mid_descent_trips_the_truck_watchdog(launch):
    pair = launch("paper-sim-1")
    pair.run.wait_for(r"\blowering\b", 120)
    time.sleep(1.5)
    assert pair.run.p.poll() is None, pair.run.log()  # still lowering
    t_kill = time.monotonic()  # CLOCK_MONOTONIC: the truck-sim's clock at rate factor 1
    pair.run.p.send_signal(signal.SIGKILL)
    assert pair.truck.wait(60) == 0, pair.truck.log()
    res = pair.results()
    trips = res["truck_sim"]["watchdog_trips"]
    assert len(trips) == 1, pair.truck.log()
    trip = trips[0]
    # commands are stamped when the truck's loop reads them, at most one tick (20 ms) late
    assert trip["last_command_at"] <= t_kill + 0.025, (trip, t_kill)
    # lift and drive commanded to zero (tilt held) from this tick on
    assert trip["hold_applied_at"] - t_kill <= 0.25, (trip, t_kill)
    # the lift's lag (0.05 m/s for its 0.3 s time constant: 15 mm), no more; the chassis stands
    assert trip["fork_height_after_s"] - trip["fork_height_at_hold"] > -0.02, pair.truck.log()
    assert abs(trip["chassis_x_after_s"] - trip["chassis_x_at_hold"]) < 1e-3
    assert res["outcome"] == "halted" and "link lost" in res["halt_reason"], pair.run.log() + pair.truck.log()
    assert res["drag_mm"] == 0.0 and res["episode"]["truck_travel_m"] == 0.0
    print(trip, t_kill)


@pytest.mark.slow
def test_link_outage_stops_both_sides(launch, proxy):
    via, made = proxy()
    pair = launch("paper-sim-1", via=via)
    pair.run.wait_for(r"\blowering\b", 120)
    time.sleep(1.0)
    made[0].outage(1.0)
    assert pair.run.wait(60) == 1, pair.run.log()
    assert "truck state stale" in pair.run_summary()["reason"]
    assert pair.truck.wait(60) == 0, pair.truck.log()
    res = pair.results()
    assert len(res["truck_sim"]["watchdog_trips"]) >= 1
    assert res["outcome"] == "halted" and res["halt_reason"]
    assert res["drag_mm"] == 0.0


@pytest.mark.slow
def test_lossy_link_completes_or_halts_with_a_reason_never_drags(launch, proxy):
    faults = Faults(drop=0.10, duplicate=0.05, reorder=0.05, delay_s=0.020, jitter_s=0.010)
    via, made = proxy(faults, seed=1)
    pair = launch("paper-sim-1", via=via)
    rc_run = pair.run.wait(240)
    assert pair.truck.wait(60) == 0, pair.truck.log()
    res = pair.results()
    summary = pair.run_summary()
    assert res["drag_mm"] <= 5.0
    if rc_run == 0:
        assert res["outcome"] == "completed"
    else:
        assert rc_run == 1 and summary["reason"], pair.run.log()
        assert res["outcome"] == "halted"
    counts = made[0].counts
    assert counts["to_truck_dropped"] > 0 and counts["to_controller_duplicated"] > 0
    # duplicates and reordered datagrams are rejected by the stream rules, on both ends
    assert res["truck_sim"]["rejected"].get("sequence", 0) > 0
    assert summary["link_rejected"].get("sequence", 0) > 0


@pytest.mark.slow
@needs_all
@pytest.mark.parametrize("scenario", ["paper-truck-1", "paper-truck-2"])
def test_table_ii_conditions_complete_over_the_link(launch, scenario):
    _assert_completed(launch(scenario))


@pytest.mark.slow
@needs_all
def test_paper_sim_3_completes_in_slow_motion(launch):
    # the cabbage cage's 36 free bodies: physics alone ran at 0.8x real time here (load 7)
    pair = launch("paper-sim-3", truck_args=["--rate-factor", "0.5"], run_args=["--rate-factor", "0.5"])
    res = _assert_completed(pair, run_timeout=400)
    assert res["truck_sim"]["rate_factor"] == 0.5


@pytest.mark.slow
@needs_all
def test_paper_sim_2_without_tilt_control_halts(launch):
    pair = launch("paper-sim-2", run_args=["--controller", "none"])
    assert pair.run.wait(240) == 1, pair.run.log()
    assert "wedged" in pair.run_summary()["reason"]
    assert pair.truck.wait(60) == 0
    res = pair.results()
    assert res["outcome"] == "halted" and res["drag_mm"] == 0.0
