"""The truck link: the binary UDP protocol between controller and truck (``docs/protocol.md``).

Pure core: :mod:`.messages` (the two messages, their enums and ranges), :mod:`.codec` (bytes).
"""

from .codec import LAYOUT, SIZES, decode, encode
from .messages import ForkCommand, LinkPhase, MessageType, ProtocolError, TruckState, TruckStatus

__all__ = [
    "LAYOUT",
    "SIZES",
    "decode",
    "encode",
    "ForkCommand",
    "LinkPhase",
    "MessageType",
    "ProtocolError",
    "TruckState",
    "TruckStatus",
]
