"""Fuzz the truck side of the link: random and mutated packets at a running fake truck.

The fake truck of ``bench/link.py`` runs as a separate process. Two phases, each against a
fresh truck:

- **alone**: no controller. Every packet sent is bad, so the truck must count every one as
  rejected, never arm and never move.
- **live**: a fake controller drives the truck at 50 Hz while bad packets arrive both from a
  stranger's socket and from the controller's own socket (replays of its real commands,
  newer sequence numbers with older sender times, and everything of the alone phase). The
  truck must reject every bad packet and accept exactly the commands the controller sent.

Every packet is bad by construction, not by asking the codec: random bytes, 1-4 flipped bits
or a burst of up to 32 (CRC-32 catches all of them at these lengths), truncations and
extensions, one field set to a bad value under a correct CRC (NaN, infinities, out of range,
unknown phase, bool byte not 0/1, reserved bytes or status bits set, wrong magic, version or
type), valid messages of the wrong direction, and in the live phase replays, time going
backwards and valid commands from a stranger.

    .venv/bin/python bench/fuzz_link.py [--packets 100000] [--seed 0] [--rate 20000]

Prints a summary; the last line is one JSON object with the counts. Exits 1 if any check fails.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import socket
import struct
import sys
import threading
import time
from collections import Counter
from dataclasses import replace

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import link as bench_link  # noqa: E402  (bench/link.py: the fake truck and controller)

from palletrack.link import LAYOUT, ForkCommand, LinkPhase, MessageType, TruckState, encode  # noqa: E402
from palletrack.link.codec import CRC_SIZE, seal  # noqa: E402

CMD = MessageType.FORK_COMMAND
FIELDS = {f.name: f for f in LAYOUT[CMD]}


def template_command(seq: int = 1, sender_ns: int | None = None) -> ForkCommand:
    return ForkCommand(
        seq=seq,
        sender_ns=time.monotonic_ns() if sender_ns is None else sender_ns,
        lift_velocity=-0.05,
        tilt_reference=0.01,
        drive_velocity=0.0,
        phase=LinkPhase.LOWERING,
    )


def with_field(packet: bytes, name: str, raw: bytes) -> bytes:
    """``packet`` (a ForkCommand) with field ``name`` set to ``raw``, CRC recomputed."""
    f = FIELDS[name]
    return seal(packet[: f.offset] + raw + packet[f.offset + f.size : -CRC_SIZE])


def bad_value(rng: random.Random) -> tuple[str, bytes]:
    """A (field, raw bytes) that no valid ForkCommand has."""
    choice = rng.randrange(8)
    if choice == 0:
        return rng.choice(["lift_velocity", "tilt_reference", "drive_velocity"]), struct.pack(
            "<d", rng.choice([math.nan, -math.nan, math.inf, -math.inf])
        )
    if choice == 1:  # any NaN pattern: exponent all ones, mantissa not zero
        bits = (0x7FF << 52) | rng.randrange(1, 1 << 52) | (rng.randrange(2) << 63)
        return rng.choice(["lift_velocity", "tilt_reference", "drive_velocity"]), struct.pack("<Q", bits)
    if choice == 2:
        name, bound = rng.choice([("lift_velocity", 1.0), ("tilt_reference", 0.5), ("drive_velocity", 3.0)])
        value = rng.choice([-1, 1]) * bound * (1 + 10 ** rng.uniform(-12, 6))
        return name, struct.pack("<d", value)
    if choice == 3:
        return "phase", bytes([rng.randrange(len(LinkPhase), 256)])
    if choice == 4:
        return "stop", bytes([rng.randrange(2, 256)])
    if choice == 5:
        name = rng.choice(["reserved_body", "reserved_header"])
        raw = bytearray(FIELDS[name].size)
        raw[rng.randrange(len(raw))] = rng.randrange(1, 256)
        return name, bytes(raw)
    if choice == 6:
        return "version", bytes([rng.choice([0, *range(2, 256)])])
    return "type", bytes([rng.choice([0, *range(3, 256)])])


def flip_bits(packet: bytes, rng: random.Random) -> bytes:
    data = bytearray(packet)
    if rng.random() < 0.5:
        bits = rng.sample(range(len(data) * 8), rng.randint(1, 4))
    else:  # one burst of up to 32 bits, first and last flipped
        length = rng.randint(2, 32)
        start = rng.randrange(len(data) * 8 - length + 1)
        bits = [start, start + length - 1] + [b for b in range(start + 1, start + length - 1) if rng.random() < 0.5]
    for b in bits:
        data[b // 8] ^= 1 << (b % 8)
    return bytes(data)


def random_bytes(rng: random.Random) -> bytes:
    size = rng.choice([rng.randrange(0, 129), 24, 56, 68])
    data = rng.randbytes(size)
    if size >= 4 and rng.random() < 0.5:
        data = b"PLTK" + data[4:]  # get past the magic now and then
    return data


def bad_packet(rng: random.Random, template: bytes) -> tuple[str, bytes]:
    """One bad packet for the truck, and its kind."""
    kind = rng.choice(["random", "bitflip", "truncate", "extend", "bad_value", "wrong_direction"])
    if kind == "random":
        return kind, random_bytes(rng)
    if kind == "bitflip":
        return kind, flip_bits(template, rng)
    if kind == "truncate":
        return kind, template[: rng.randrange(len(template))]
    if kind == "extend":
        return kind, template + rng.randbytes(rng.randint(1, 64))
    if kind == "bad_value":
        return kind, with_field(template, *bad_value(rng))
    state = TruckState(
        seq=rng.randrange(1, 1 << 32), sender_ns=time.monotonic_ns(), reach=0.0, fork_height=1.0, tilt=0.0,
        odometry=0.0, limit_switch=False,
    )  # fmt: skip
    return kind, encode(state)


class Pacer:
    """Sends at about ``rate`` packets/s, in bursts, so the truck's socket never overflows."""

    def __init__(self, rate: float, burst: int = 100):
        self.interval, self.burst = burst / rate, burst
        self.n, self.t = 0, time.monotonic()

    def tick(self) -> None:
        self.n += 1
        if self.n % self.burst == 0:
            self.t += self.interval
            time.sleep(max(0.0, self.t - time.monotonic()))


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
            roll = rng.random()
            if roll < 0.1 and sock is ctrl.link.sock:
                kind, data = "replay", encode(replace(last, seq=rng.randint(max(1, last.seq - 100), last.seq)))
            elif roll < 0.2 and sock is ctrl.link.sock:  # newer sequence, sender time going backwards
                kind, data = "time_backwards", encode(replace(last, seq=last.seq + 10**6, sender_ns=last.sender_ns // 2))
            elif roll < 0.3 and sock is stranger:  # a valid, newer command from a stranger
                kind, data = "stranger_valid", encode(replace(last, seq=last.seq + 10**6, sender_ns=last.sender_ns + 1))
            else:
                kind, data = bad_packet(rng, encode(replace(last, seq=last.seq + 1)))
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
    ap.add_argument("--rate", type=float, default=20_000.0, help="packets per second")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    t0 = time.monotonic()
    alone = phase_alone(args.packets // 2, rng, args.rate)
    live = phase_live(args.packets - args.packets // 2, rng, args.rate)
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
    result = {
        "bench": "fuzz_link",
        "seed": args.seed,
        "packets": args.packets,
        "seconds": round(time.monotonic() - t0, 1),
        "crashes": sum(not p["checks"]["no_crash"] for p in (alone, live)),
        "ok": ok,
        "alone": alone,
        "live": live,
    }
    print(json.dumps(result))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
