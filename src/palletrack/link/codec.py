"""Bytes of the truck link: ``encode(msg) -> bytes`` and ``decode(data) -> msg``.

Pure ``struct`` and ``zlib``: no sockets, no clocks, no per-peer state (sequence and time
rules live in :mod:`palletrack.link.stream`). The byte layout is declared once, in
:data:`LAYOUT`; the ``struct`` formats, the offsets and the tables of ``docs/protocol.md``
(checked by the tests) all follow from it.

Every message: a 24-byte header, a fixed-size body, then a CRC-32 (zlib's, i.e.
CRC-32/ISO-HDLC) of all bytes before it, as a little-endian u32 in the last 4 bytes.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from .messages import ForkCommand, Message, MessageType, ProtocolError, TruckState

__all__ = [
    "MAGIC",
    "VERSION",
    "HEADER_SIZE",
    "CRC_SIZE",
    "SIZES",
    "LAYOUT",
    "WireField",
    "encode",
    "decode",
    "seal",
    "crc32",
    "peek_type",
]

MAGIC = b"PLTK"
VERSION = 1
CRC_SIZE = 4

_CTYPES = {"4s": "char[4]", "B": "u8", "H": "u16", "I": "u32", "Q": "u64", "d": "f64", "2s": "u8[2]", "3s": "u8[3]"}


@dataclass(frozen=True)
class WireField:
    """One field on the wire: byte ``offset``, ``size``, C-like ``ctype``, ``name`` and its
    ``struct`` code."""

    offset: int
    size: int
    ctype: str
    name: str
    code: str


_HEADER = (
    ("magic", "4s"),
    ("version", "B"),
    ("type", "B"),
    ("reserved_header", "H"),
    ("seq", "Q"),
    ("sender_ns", "Q"),
)
_BODIES = {
    MessageType.TRUCK_STATE: (
        ("reach", "d"),
        ("fork_height", "d"),
        ("tilt", "d"),
        ("odometry", "d"),
        ("status", "I"),
        ("limit_switch", "B"),
        ("reserved_body", "3s"),
    ),
    MessageType.FORK_COMMAND: (
        ("lift_velocity", "d"),
        ("tilt_reference", "d"),
        ("drive_velocity", "d"),
        ("phase", "B"),
        ("stop", "B"),
        ("reserved_body", "2s"),
    ),
}
_CRC_FIELD = ("crc", "I")


def _layout(body) -> tuple[WireField, ...]:
    fields, offset = [], 0
    for name, code in (*_HEADER, *body, _CRC_FIELD):
        size = struct.calcsize("<" + code)
        fields.append(WireField(offset, size, _CTYPES[code], name, code))
        offset += size
    return tuple(fields)


LAYOUT: dict[MessageType, tuple[WireField, ...]] = {t: _layout(b) for t, b in _BODIES.items()}
HEADER_SIZE = sum(struct.calcsize("<" + code) for _, code in _HEADER)
SIZES: dict[MessageType, int] = {t: f[-1].offset + f[-1].size for t, f in LAYOUT.items()}
_STRUCTS = {t: struct.Struct("<" + "".join(f.code for f in fields[:-1])) for t, fields in LAYOUT.items()}
_HEAD = struct.Struct("<" + "".join(code for _, code in _HEADER))
_CRC = struct.Struct("<I")
_CLASSES: dict[MessageType, type] = {TruckState.TYPE: TruckState, ForkCommand.TYPE: ForkCommand}
_TYPE_CODES = frozenset(int(t) for t in MessageType)


def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC (zlib, Ethernet, PNG): poly 0x04C11DB7 reflected, init and final XOR
    0xFFFFFFFF; ``crc32(b"123456789") == 0xCBF43926``."""
    return zlib.crc32(data) & 0xFFFFFFFF


def seal(unsealed: bytes) -> bytes:
    """Append the CRC of ``unsealed`` (a message without its last 4 bytes)."""
    return unsealed + _CRC.pack(crc32(unsealed))


def encode(msg: Message) -> bytes:
    """The wire bytes of a (by construction valid) message."""
    t = msg.TYPE
    head = (MAGIC, VERSION, int(t), 0, msg.seq, msg.sender_ns)
    if t is MessageType.TRUCK_STATE:
        body = (msg.reach, msg.fork_height, msg.tilt, msg.odometry, int(msg.status), int(msg.limit_switch), b"\0" * 3)
    else:
        body = (msg.lift_velocity, msg.tilt_reference, msg.drive_velocity, int(msg.phase), int(msg.stop), b"\0" * 2)
    return seal(_STRUCTS[t].pack(*head, *body))


def peek_type(data: bytes) -> MessageType:
    """The message type named by a packet's header, after checking size, magic and version
    (not yet the CRC)."""
    if len(data) < HEADER_SIZE:
        raise ProtocolError("size", f"{len(data)} bytes, shorter than the {HEADER_SIZE}-byte header")
    magic, version, type_code, _, _, _ = _HEAD.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError("magic", f"magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise ProtocolError("version", f"protocol version {version}, this side speaks {VERSION}")
    if type_code not in _TYPE_CODES:
        raise ProtocolError("type", f"unknown message type {type_code}")
    t = MessageType(type_code)
    if len(data) != SIZES[t]:
        raise ProtocolError("size", f"{len(data)} bytes, a {_CLASSES[t].__name__} has {SIZES[t]}")
    return t


def _flag(name: str, value: int) -> bool:
    if value not in (0, 1):
        raise ProtocolError("field", f"{name} byte is {value}, must be 0 or 1")
    return bool(value)


def decode(data: bytes) -> Message:
    """Parse and check one packet; raises :class:`ProtocolError` on anything wrong.

    Checks, in this order: length against the header, magic, version, type, length against
    the type, CRC, reserved bytes, enum/bool/flag values, then float values (``nonfinite``
    before ``range``). Sequence and time rules need per-peer state: see
    :class:`palletrack.link.stream.Receiver`.
    """
    t = peek_type(data)
    (received,) = _CRC.unpack_from(data, len(data) - CRC_SIZE)
    computed = crc32(data[: len(data) - CRC_SIZE])
    if received != computed:
        raise ProtocolError("crc", f"CRC 0x{received:08x} in the packet, 0x{computed:08x} computed")
    _, _, _, reserved_header, seq, sender_ns, *body = _STRUCTS[t].unpack_from(data)
    if reserved_header != 0 or any(body[-1]):
        raise ProtocolError("field", "reserved bytes are not zero")
    if t is MessageType.TRUCK_STATE:
        reach, fork_height, tilt, odometry, status, limit_switch, _ = body
        return TruckState(
            seq=seq, sender_ns=sender_ns, reach=reach, fork_height=fork_height, tilt=tilt,
            odometry=odometry, limit_switch=_flag("limit_switch", limit_switch), status=status,
        )  # fmt: skip
    lift, tilt_ref, drive, phase, stop, _ = body
    return ForkCommand(
        seq=seq, sender_ns=sender_ns, lift_velocity=lift, tilt_reference=tilt_ref,
        drive_velocity=drive, phase=phase, stop=_flag("stop", stop),
    )  # fmt: skip
