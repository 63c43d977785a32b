"""The truck link: the binary UDP protocol between controller and truck (``docs/protocol.md``).

Pure core: :mod:`.messages` (the two messages, their enums and ranges), :mod:`.codec`
(bytes), :mod:`.stream` (per-peer sequence/time rules and rejection counts),
:mod:`.convert` (to and from the core's ``ForkState`` and ``ForkCommand``),
:mod:`.watchdog` (the truck's command watchdog and stop rules). Adapter: :mod:`.udp`.
"""

from .codec import LAYOUT, SIZES, decode, encode
from .convert import from_command, from_fork_state, to_fork_state
from .messages import ForkCommand, LinkPhase, MessageType, ProtocolError, TruckState, TruckStatus
from .stream import Receiver
from .udp import CommandLink, TruckLink, parse_address
from .watchdog import CommandGate, CommandWatchdog, Setpoint

__all__ = [
    "LAYOUT",
    "SIZES",
    "decode",
    "encode",
    "from_command",
    "from_fork_state",
    "to_fork_state",
    "ForkCommand",
    "LinkPhase",
    "MessageType",
    "ProtocolError",
    "TruckState",
    "TruckStatus",
    "Receiver",
    "CommandLink",
    "TruckLink",
    "parse_address",
    "CommandGate",
    "CommandWatchdog",
    "Setpoint",
]
