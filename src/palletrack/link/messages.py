"""The two truck-link messages, their enums and the value ranges the protocol accepts.

Both messages are frozen dataclasses that check themselves on construction: a message that
exists is one that may go on the wire. A bad value raises :class:`ProtocolError` with the
same machine-readable ``code`` the decoder uses, so "the sender tried to send NaN" and "a
NaN arrived" read alike.

Units are SI and radians, signs as in :mod:`palletrack.kinematics.truck` (positive tilt
lowers the tips; positive lift is up; positive drive is forward along x of ``o``).
The ranges below are plausibility bounds of the protocol, wider than any one truck's joint
limits; the truck still clamps commands to its own limits.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import ClassVar

__all__ = [
    "ProtocolError",
    "TruckStatus",
    "LinkPhase",
    "MessageType",
    "TruckState",
    "ForkCommand",
    "Message",
    "RANGES",
    "U64_MAX",
]

U64_MAX = 2**64 - 1

# Inclusive [lo, hi] for every float field, in the field's unit (m, rad, m/s).
RANGES: dict[str, tuple[float, float]] = {
    "reach": (-5.0, 5.0),
    "fork_height": (-1.0, 20.0),
    "tilt": (-0.5, 0.5),
    "odometry": (-1.0e6, 1.0e6),
    "lift_velocity": (-1.0, 1.0),
    "tilt_reference": (-0.5, 0.5),
    "drive_velocity": (-3.0, 3.0),
}


class ProtocolError(ValueError):
    """A message that must not be sent or must not be believed.

    ``code`` is one short word, stable across versions, for counting and tests:

    - ``size``: not the length of the message its type names (or shorter than a header);
    - ``magic``, ``version``, ``type``: header bytes that are not this protocol's;
    - ``crc``: the CRC-32 does not match the bytes it covers;
    - ``nonfinite``: a NaN or infinite float;
    - ``range``: a float outside :data:`RANGES`, or an integer outside its type;
    - ``field``: an invalid enum, bool or flag value, or a reserved byte that is not zero;
    - ``unexpected``: a valid message of the other direction's type;
    - ``peer``: from another address than the stream's peer;
    - ``sequence``: a sequence number not newer than the last accepted one (replayed,
      duplicated or reordered);
    - ``time``: a sender time before the last accepted one.
    """

    CODES: ClassVar[tuple[str, ...]] = (
        "size", "magic", "version", "type", "crc", "nonfinite", "range", "field",
        "unexpected", "peer", "sequence", "time",
    )  # fmt: skip

    def __init__(self, code: str, detail: str):
        if code not in self.CODES:
            raise ValueError(f"unknown ProtocolError code {code!r}")
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail


class TruckStatus(enum.IntFlag):
    """Status and fault bits of a :class:`TruckState` (u32; bits not listed must be 0).

    Any bit set means the truck is not executing motion commands as asked; a controller
    treats every one of them as a reason to halt.
    """

    COMMAND_WATCHDOG_TRIPPED = 1 << 0  # not armed: no valid command for the timeout, or none yet
    ESTOP = 1 << 1  # emergency stop pressed or safety circuit open
    LIFT_FAULT = 1 << 2
    TILT_FAULT = 1 << 3
    DRIVE_FAULT = 1 << 4
    MANUAL_OVERRIDE = 1 << 5  # an operator has the controls
    SENSOR_FAULT = 1 << 6  # a reported value is not trustworthy


TRUCK_STATUS_MASK = 0
for _bit in TruckStatus:
    TRUCK_STATUS_MASK |= int(_bit)
del _bit


class LinkPhase(enum.IntEnum):
    """Wire code (u8) of the controller's phase; mirrors :class:`palletrack.control.Phase`
    member by member (same names)."""

    IDLE = 0
    LOWERING = 1
    ALIGNING = 2
    WITHDRAWING = 3
    DONE = 4
    HALTED = 5


PHASE_CODES = frozenset(int(p) for p in LinkPhase)


class MessageType(enum.IntEnum):
    """Wire code (u8) of the message type in the header."""

    TRUCK_STATE = 1
    FORK_COMMAND = 2


def _check_u64(name: str, value: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool):
        raise ProtocolError("range", f"{name} must be an int, got {type(value).__name__}")
    if not 0 <= value <= U64_MAX:
        raise ProtocolError("range", f"{name}={value} outside [0, 2**64 - 1]")


def _checked_float(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError("field", f"{name} must be a float, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ProtocolError("nonfinite", f"{name}={value}")
    lo, hi = RANGES[name]
    if not lo <= value <= hi:
        raise ProtocolError("range", f"{name}={value!r} outside [{lo}, {hi}]")
    return value


def _check_bool(name: str, value: bool) -> None:
    if not isinstance(value, bool):
        raise ProtocolError("field", f"{name} must be a bool, got {value!r}")


class _Checked:
    """Shared construction checks: the header ints, then each float field by name."""

    FLOATS: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        _check_u64("seq", self.seq)
        _check_u64("sender_ns", self.sender_ns)
        for name in self.FLOATS:
            object.__setattr__(self, name, _checked_float(name, getattr(self, name)))


@dataclass(frozen=True, kw_only=True)
class TruckState(_Checked):
    """Truck -> controller at 50 Hz: the joint state and the truck's status bits.

    ``seq`` and ``sender_ns`` are the header: the sender's message counter and its
    monotonic clock at the measurement (ns).
    """

    TYPE: ClassVar[MessageType] = MessageType.TRUCK_STATE
    FLOATS: ClassVar[tuple[str, ...]] = ("reach", "fork_height", "tilt", "odometry")

    seq: int
    sender_ns: int
    reach: float
    fork_height: float
    tilt: float
    odometry: float
    limit_switch: bool
    status: TruckStatus = TruckStatus(0)

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_bool("limit_switch", self.limit_switch)
        if isinstance(self.status, bool) or not isinstance(self.status, int):
            raise ProtocolError("field", f"status must be TruckStatus bits, got {self.status!r}")
        if int(self.status) & ~TRUCK_STATUS_MASK:
            raise ProtocolError("field", f"status 0x{int(self.status):08x} sets reserved bits")
        object.__setattr__(self, "status", TruckStatus(int(self.status)))


@dataclass(frozen=True, kw_only=True)
class ForkCommand(_Checked):
    """Controller -> truck at 50 Hz: set points, the controller's phase and a stop flag.

    When ``stop`` is set or the phase is DONE or HALTED (:attr:`stops_motion`), the truck
    applies zero lift and drive velocity and holds the tilt where it is, whatever the
    velocity fields say.
    """

    TYPE: ClassVar[MessageType] = MessageType.FORK_COMMAND
    FLOATS: ClassVar[tuple[str, ...]] = ("lift_velocity", "tilt_reference", "drive_velocity")

    seq: int
    sender_ns: int
    lift_velocity: float
    tilt_reference: float
    drive_velocity: float
    phase: LinkPhase
    stop: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_bool("stop", self.stop)
        if isinstance(self.phase, bool) or not isinstance(self.phase, int) or self.phase not in PHASE_CODES:
            raise ProtocolError("field", f"phase {self.phase!r} is not a LinkPhase")
        object.__setattr__(self, "phase", LinkPhase(self.phase))

    @property
    def stops_motion(self) -> bool:
        return self.stop or self.phase in (LinkPhase.DONE, LinkPhase.HALTED)


Message = TruckState | ForkCommand
