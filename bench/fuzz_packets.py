"""The fuzzer's packets (``bench/fuzz_link.py``): every one bad for the truck by construction.

Random bytes, 1-4 flipped bits or a burst of up to 32 (CRC-32 catches all of them at these
lengths), truncations and extensions, one field set to a bad value under a correct CRC (NaN,
infinities, out of range, unknown phase, bool byte not 0/1, reserved bytes set, wrong magic,
version or type), valid messages of the wrong direction; with a live controller also replays
of its commands, newer sequence numbers with older sender times, and valid newer commands
from a stranger's socket. The templates command motion (lowering at 0.05 m/s): a truck that
accepted one would move.
"""

from __future__ import annotations

import math
import random
import struct
import time
from dataclasses import replace

from palletrack.link import LAYOUT, ForkCommand, LinkPhase, MessageType, TruckState, encode
from palletrack.link.codec import CRC_SIZE, seal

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


def live_packet(rng: random.Random, last: ForkCommand, from_controller: bool) -> tuple[str, bytes]:
    """A bad packet while a controller drives the truck (``last``: its newest command), sent
    from the controller's own socket or (``from_controller`` false) from a stranger's."""
    roll = rng.random()
    if roll < 0.1 and from_controller:
        return "replay", encode(replace(last, seq=rng.randint(max(1, last.seq - 100), last.seq)))
    if roll < 0.2 and from_controller:  # newer sequence, sender time going backwards
        return "time_backwards", encode(replace(last, seq=last.seq + 10**6, sender_ns=last.sender_ns // 2))
    if roll < 0.3 and not from_controller:  # a valid, newer command from a stranger, asking for motion
        moving = replace(last, seq=last.seq + 10**6, sender_ns=last.sender_ns + 1, lift_velocity=-0.05,
                         phase=LinkPhase.LOWERING, stop=False)
        return "stranger_valid", encode(moving)
    return bad_packet(rng, encode(template_command(seq=last.seq + 1)))
