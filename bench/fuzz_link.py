"""Fuzz the truck side of the link: random and mutated packets at a running truck.

``--target truck-sim`` (the default): a ``palletrack truck-sim paper-sim-1`` in its own
process, paced to the clock. Two phases against the same truck:

- **alone**: no controller yet. Every packet is bad (:mod:`fuzz_packets`); the truck must
  count every one as rejected and never take a first command from any of them.
- **live**: a controller (here, in a thread) arms the truck with stop commands and keeps it
  holding still at 50 Hz, while bad packets arrive both from a stranger's socket and from the
  controller's own (replays, time going backwards, valid motion commands from the stranger,
  and everything of the alone phase). Then the controller ends the episode (phase DONE).

Judged from the truck-sim's own ``results.json``: its exit status, its rejection counters (by
reason) against the packets sent, the commands it accepted against those the controller sent,
its socket's kernel drops (``/proc/net/udp``: packets that never reached it, at most 5 %;
every packet that did must be rejected), and the simulator's ground truth over the whole
episode: the fork's height and tilt and the chassis' position must not have changed
(every bad packet asks for motion).

``--target fake``: the same two phases, each against a fresh fake truck of ``bench/link.py``
(no MuJoCo; seconds instead of a minute).

    .venv/bin/python bench/fuzz_link.py [--packets 100000] [--seed 0] [--rate R] [--target truck-sim|fake]

Prints a summary; the last line is one JSON object with the counts. Exits 1 if any check fails.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import socket
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import link as bench_link  # noqa: E402  (bench/link.py: the fake truck and controller)
from fuzz_packets import Pacer, bad_packet, live_packet, template_command  # noqa: E402

from palletrack import control  # noqa: E402
from palletrack.link import TruckLink, encode  # noqa: E402

# the truck's true motion allowed over a fuzzed episode: none beyond the physics' settling
STILL = {"fork_height_m": 1e-4, "tilt_rad": 1e-4, "chassis_x_m": 1e-4}


# --- against a running truck-sim ---------------------------------------------------------------
class HoldController:
    """Arms the truck with stop commands and keeps it holding still at 50 Hz (tilt held where
    the truck reports it); ``finish()`` sends DONE, which ends the truck-sim's episode."""

    def __init__(self, truck: tuple[str, int]):
        self.link = TruckLink(truck, bind=("127.0.0.1", 0))
        self.sent = 0
        self.first_sent_at: float | None = None
        self.armed_at: float | None = None
        self.tilt = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "HoldController":
        self._thread.start()
        return self

    def _send(self, phase: control.Phase) -> None:
        self.link.send_command(control.ForkCommand.hold(self.tilt, phase), stop=True)
        self.sent += 1

    def _run(self) -> None:
        self.first_sent_at = time.monotonic()
        next_t = self.first_sent_at
        while not self._stop.is_set():
            for msg, _ in self.link.poll():
                self.tilt = msg.tilt
                if self.armed_at is None and not msg.status:
                    self.armed_at = time.monotonic()
            self._send(control.Phase.IDLE)
            next_t += 0.02
            time.sleep(max(0.0, next_t - time.monotonic()))

    def finish(self) -> None:
        self._stop.set()
        self._thread.join()
        self._send(control.Phase.DONE)
        self.link.close()


def _send_bad(n: int, rng: random.Random, rate: float, address, ctrl: HoldController | None, kinds: Counter) -> None:
    pacer = Pacer(rate, burst=10)  # small bursts: the truck's socket holds ~200 of them (rmem_default)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        for _ in range(n):
            if ctrl is None:
                kind, data = bad_packet(rng, encode(template_command(seq=rng.randrange(1, 1 << 40))))
                sock = stranger
            else:
                sock = ctrl.link.sock if rng.random() < 0.5 else stranger
                kind, data = live_packet(rng, ctrl.link.last_sent, sock is ctrl.link.sock)
            sock.sendto(data, address)
            kinds[kind] += 1
            pacer.tick()


def fuzz_truck_sim(n: int, rng: random.Random, rate: float, out: Path) -> dict:
    from palletrack.deploy.loopback import Proc, free_port

    udp, tcp = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    address = ("127.0.0.1", udp)
    truck = Proc(["truck-sim", "paper-sim-1", "--bind", f"127.0.0.1:{udp}", "--zenoh-listen", f"tcp/127.0.0.1:{tcp}",
                  "--out", str(out)])
    kinds = {"alone": Counter(), "live": Counter()}
    try:
        truck.wait_for("paced to the clock", 120)
        t0 = time.monotonic()
        _send_bad(n // 2, rng, rate, address, None, kinds["alone"])
        alone_end = time.monotonic()
        time.sleep(0.5)
        drops_alone = bench_link.socket_drops(udp)
        ctrl = HoldController(address).start()
        deadline = time.monotonic() + 10.0
        while ctrl.armed_at is None and time.monotonic() < deadline:
            time.sleep(0.01)
        if ctrl.armed_at is None:
            raise RuntimeError(f"the truck-sim was not armed within 10 s:\n{truck.log()}")
        _send_bad(n - n // 2, rng, rate, address, ctrl, kinds["live"])
        time.sleep(0.5)
        drops = bench_link.socket_drops(udp)
        ctrl.finish()
        code = truck.wait(120)
        seconds = time.monotonic() - t0
    finally:
        truck.kill()
    res_path = out / "results.json"
    if not res_path.exists():
        return {"sent": n, "truck_exit_code": code, "checks": {"no_crash": False}, "log": truck.log()}
    rec = json.loads(res_path.read_text())[0]
    ts = rec["truck_sim"]
    rejected = sum(ts["rejected"].values())
    moved = {k: ts["truth_range"][k] for k in STILL}
    # On a loaded machine the truck can fall behind and the kernel drop packets from its
    # socket's buffer (58 of 6000 with a sweep and the test suite running, load 4.9): those
    # never reached it, bad ones and the controller's alike (78, one of them a command, at
    # load 4.9). Every packet that reached it is rejected or accepted; none of the bad ones
    # accepted, none of the controller's rejected; few may be dropped. (A dropped command and
    # an accepted bad packet would balance: with drops the counts bound that, they cannot
    # exclude it; without drops they are exact.)
    lost = drops or 0
    accepted = ts["commands_accepted"]
    checks = {
        "no_crash": code == 0,
        "few_kernel_drops": drops is not None and drops <= 0.05 * n,
        "every_bad_packet_rejected": rejected + accepted == n + ctrl.sent - lost and n - lost <= rejected <= n,
        "accepted_exactly_the_controllers_commands": ctrl.sent - lost <= accepted <= ctrl.sent and (lost > 0 or accepted == ctrl.sent),
        "no_command_taken_before_the_controller": ts["first_command_at_s"] >= ctrl.first_sent_at > alone_end,
        "never_moved": all(moved[k] <= STILL[k] for k in STILL),
    }
    return {"target": "truck-sim", "sent": n, "kinds": {k: dict(v) for k, v in kinds.items()}, "seconds": round(seconds, 1),
            "truck_exit_code": code, "rejected": ts["rejected"], "rejected_total": rejected,
            "commands_accepted": ts["commands_accepted"], "controller_commands": ctrl.sent,
            "kernel_drops": {"after_alone": drops_alone, "at_end": drops}, "truth_range": moved,
            "watchdog_trips": len(ts["watchdog_trips"]), "tick_lag_ms": ts["tick_lag_ms"], "end_reason": ts["end_reason"],
            "checks": checks}


# --- against bench/link.py's fake truck ------------------------------------------------------
def stop_truck(proc, n: int, kinds: Counter, checks) -> dict:
    """End the fake truck, read its report and judge it with ``checks(truck) -> dict``."""
    proc.terminate()
    code, truck = bench_link.truck_report(proc, timeout=10.0)
    result = {"sent": n, "kinds": dict(kinds), "truck_exit_code": code, "truck": truck}
    if truck is None:
        return {**result, "checks": {"no_crash": False}}
    rejected = sum(truck["rejected"].values())
    return {**result, "checks": {"no_crash": True, "every_bad_packet_rejected": rejected == n, **checks(truck)}}


def phase_alone(n: int, rng: random.Random, rate: float) -> dict:
    proc, address = bench_link.spawn_truck(seconds=3600)
    kinds: Counter[str] = Counter()
    pacer = Pacer(rate)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        for _ in range(n):
            template = encode(template_command(seq=rng.randrange(1, 1 << 40)))
            kind, data = bad_packet(rng, template)
            stranger.sendto(data, address)
            kinds[kind] += 1
            pacer.tick()
    time.sleep(0.3)
    return stop_truck(
        proc, n, kinds,
        lambda truck: {
            "none_accepted": truck["commands_accepted"] == 0,
            "never_armed": not truck["ever_armed"],
            "never_moved": not truck["moved"] and truck["fork_height_change_m"] == 0.0,
        },
    )  # fmt: skip


def phase_live(n: int, rng: random.Random, rate: float) -> dict:
    proc, address = bench_link.spawn_truck(seconds=3600)
    ctrl = bench_link.FakeController(address)
    done = threading.Event()
    runner = threading.Thread(target=ctrl.run, kwargs={"should_stop": done.is_set}, daemon=True)
    runner.start()
    deadline = time.monotonic() + 5.0
    while ctrl.armed_after is None:  # let the handshake finish first
        if time.monotonic() > deadline or not runner.is_alive():
            raise RuntimeError("the fake truck was not armed within 5 s")
        time.sleep(0.01)
    kinds: Counter[str] = Counter()
    pacer = Pacer(rate)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        for _ in range(n):
            last = ctrl.link.last_sent
            sock = ctrl.link.sock if rng.random() < 0.5 else stranger
            kind, data = live_packet(rng, last, sock is ctrl.link.sock)
            sock.sendto(data, address)
            kinds[kind] += 1
            pacer.tick()
    time.sleep(0.3)
    done.set()
    runner.join()
    time.sleep(0.1)
    ctrl.close()
    result = stop_truck(
        proc, n, kinds,
        lambda truck: {
            "accepted_exactly_the_controllers_commands": truck["commands_accepted"] == ctrl.sent,
            "controller_saw_no_bad_states": not ctrl.link.rejected,
        },
    )  # fmt: skip
    return {**result, "controller_commands": ctrl.sent, "controller_states": ctrl.states}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--packets", type=int, default=100_000, help="bad packets in all (half per phase)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--target", choices=["truck-sim", "fake"], default="truck-sim")
    ap.add_argument("--rate", type=float, default=None, help="packets per second (default 3000 truck-sim, 20000 fake)")
    ap.add_argument("--out", type=Path, default=None, help="truck-sim's --out (default: a temporary directory)")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    t0 = time.monotonic()
    result = {"bench": "fuzz_link", "target": args.target, "seed": args.seed, "packets": args.packets,
              "loadavg_1min": round(os.getloadavg()[0], 2)}
    if args.target == "truck-sim":
        with tempfile.TemporaryDirectory() as tmp:
            run = fuzz_truck_sim(args.packets, rng, args.rate or 3000.0, args.out or Path(tmp) / "truck-sim")
        ok = all(run["checks"].values())
        print(f"truck-sim: sent {run['sent']} bad packets ({run.get('kinds')}), rejected {run.get('rejected_total')} "
              f"{run.get('rejected')}, accepted {run.get('commands_accepted')} of the controller's "
              f"{run.get('controller_commands')}, kernel drops {run.get('kernel_drops')}, true motion {run.get('truth_range')}")
        print(f"  checks: {run['checks']}")
        result.update(crashes=int(not run["checks"]["no_crash"]), ok=ok, truck_sim=run)
    else:
        rate = args.rate or 20_000.0
        alone = phase_alone(args.packets // 2, rng, rate)
        live = phase_live(args.packets - args.packets // 2, rng, rate)
        ok = all(alone["checks"].values()) and all(live["checks"].values())
        for name, phase in (("alone", alone), ("live", live)):
            t = phase["truck"]
            if t is None:
                print(f"{name}: the fake truck crashed (exit code {phase['truck_exit_code']})")
                continue
            print(f"{name}: sent {phase['sent']} bad packets, truck rejected {sum(t['rejected'].values())} "
                  f"{t['rejected']}, accepted {t['commands_accepted']}, kernel drops {t['kernel_drops']}, "
                  f"watchdog trips {t['watchdog_trips']}")  # fmt: skip
            print(f"  checks: {phase['checks']}")
        result.update(crashes=sum(not p["checks"]["no_crash"] for p in (alone, live)), ok=ok, alone=alone, live=live)
    result["seconds"] = round(time.monotonic() - t0, 1)
    print(json.dumps(result))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
