"""Per-peer receive rules: one stream of one message type from one peer.

``Receiver.accept(data, receive_time, source)`` decodes a packet and checks it against the
stream so far; it returns the message or raises :class:`ProtocolError`, and counts every
rejection by its code in ``rejected``. A receive loop catches exactly ``ProtocolError``.

Rules (``docs/protocol.md``, "Sequence and time"):

- the sequence number must be greater than the last accepted one (gaps are losses,
  counted in ``lost``, not errors); the sender time must not be before the last accepted;
- the stream belongs to one peer: the ``source`` given at construction, or else the source
  of the first accepted packet; packets from elsewhere are ``peer`` rejections;
- after ``resync_after_s`` without an accepted packet the stream forgets its sequence,
  time and peer, and the next valid packet starts it again. That is how a restarted sender
  (sequence back at 1) is taken back, never sooner than the silence that trips the other
  side's watchdog.
"""

from __future__ import annotations

from collections import Counter
from typing import Hashable

from .codec import decode
from .messages import Message, ProtocolError

__all__ = ["Receiver"]


class Receiver:
    """Accepts one message type from one peer; counts what it rejects.

    Parameters
    ----------
    expect : the message class this stream carries (``TruckState`` or ``ForkCommand``).
    resync_after_s : silence (s, on the receive clock) after which the stream starts over;
        ``None``: never.
    source : the only peer to accept from (any hashable, e.g. ``(ip, port)``); ``None``: the
        first accepted packet's source, until a resync.
    """

    def __init__(self, expect: type, *, resync_after_s: float | None = None, source: Hashable | None = None):
        if resync_after_s is not None and not resync_after_s > 0:
            raise ValueError(f"resync_after_s must be > 0 or None, got {resync_after_s}")
        self.expect = expect
        self.resync_after_s = resync_after_s
        self.fixed_source = source
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.lost = 0  # sequence numbers skipped between accepted packets
        self.resyncs = 0  # times the stream started over after a silence
        self.last: Message | None = None
        self.last_receive_time: float | None = None
        self.source: Hashable | None = source

    def live(self, receive_time: float) -> bool:
        """Whether the stream still holds its sequence, time and peer at ``receive_time``."""
        if self.last_receive_time is None:
            return False
        return self.resync_after_s is None or receive_time - self.last_receive_time < self.resync_after_s

    def accept(self, data: bytes, receive_time: float, source: Hashable | None = None) -> Message:
        try:
            msg = decode(data)
            self._check(msg, receive_time, source)
        except ProtocolError as e:
            self.rejected[e.code] += 1
            raise
        if self.last is not None and self.live(receive_time):
            self.lost += msg.seq - self.last.seq - 1
        elif self.last is not None:
            self.resyncs += 1
        self.last = msg
        self.last_receive_time = receive_time
        self.source = source if self.fixed_source is None else self.fixed_source
        self.accepted += 1
        return msg

    def _check(self, msg: Message, receive_time: float, source: Hashable | None) -> None:
        if not isinstance(msg, self.expect):
            raise ProtocolError("unexpected", f"a {type(msg).__name__} on a {self.expect.__name__} stream")
        live = self.live(receive_time)
        owner = self.fixed_source if self.fixed_source is not None else (self.source if live else None)
        if owner is not None and source != owner:
            raise ProtocolError("peer", f"from {source}, the stream's peer is {owner}")
        if not live:
            return
        last = self.last
        if msg.seq <= last.seq:
            raise ProtocolError("sequence", f"seq {msg.seq} not newer than the last accepted {last.seq}")
        if msg.sender_ns < last.sender_ns:
            raise ProtocolError("time", f"sender time {msg.sender_ns} ns before the last accepted {last.sender_ns} ns")
