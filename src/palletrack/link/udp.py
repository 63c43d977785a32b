"""UDP endpoints of the truck link (the adapter; IPv4, non-blocking, no threads).

- :class:`TruckLink`, on the controller: ``send_command(cmd)`` and ``poll()`` for the
  states that arrived, each with its receive time on the controller's monotonic clock.
- :class:`CommandLink`, on the truck: ``poll()`` for the latest valid command,
  ``setpoint(tilt_now)`` for what to apply (the watchdog's and the stop rules, see
  :mod:`palletrack.link.watchdog`), ``send_state(state)`` to the peer: the fixed ``peer``
  if given, else the source of the last valid command.

Neither blocks: call ``poll()`` from your own loop, or wait on ``fileno()`` with
``select``. ``poll()`` reads at most ``max_packets_per_poll`` datagrams, so a flood cannot
hold up the caller's loop; ``rcvbuf_bytes`` enlarges the socket's receive buffer. Every packet is stamped when it is read; bad packets are counted by reason in
``rejected`` and never raise out of ``poll()``. Both take a ``clock_ns`` (default
``time.monotonic_ns``) for sender times and receive stamps, so a simulated clock can drive
them.
"""

from __future__ import annotations

import socket
import time
from typing import Callable

from palletrack import control
from palletrack.kinematics import ForkState

from .codec import encode
from .convert import from_command, from_fork_state
from .messages import ForkCommand, ProtocolError, TruckState, TruckStatus
from .stream import Receiver
from .watchdog import CommandGate, CommandWatchdog, Setpoint

__all__ = ["Address", "parse_address", "TruckLink", "CommandLink"]

Address = tuple[str, int]
_RECV_BYTES = 2048  # larger than any message: longer datagrams arrive cut, still the wrong size


def parse_address(text: str | Address) -> Address:
    """``"HOST:PORT"`` (or a ``(host, port)`` pair) resolved to an IPv4 ``(ip, port)``."""
    if isinstance(text, str):
        host, sep, port_text = text.rpartition(":")
        if not sep or not host or not port_text.isdigit():
            raise ValueError(f"address {text!r}: expected HOST:PORT")
        port = int(port_text)
    else:
        host, port = text
    if not 0 <= port <= 65535:
        raise ValueError(f"address {host}:{port}: port outside 0..65535")
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as e:
        raise ValueError(f"address {host}:{port}: cannot resolve ({e})") from e
    ip, port = infos[0][4][:2]
    return ip, port


class _Endpoint:
    def __init__(
        self, bind: str | Address, clock_ns: Callable[[], int], max_packets_per_poll: int, rcvbuf_bytes: int | None
    ):
        if max_packets_per_poll < 1:
            raise ValueError(f"max_packets_per_poll must be >= 1, got {max_packets_per_poll}")
        self.clock_ns = clock_ns
        self.max_packets_per_poll = max_packets_per_poll
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        if rcvbuf_bytes is not None:  # the kernel caps it at net.core.rmem_max
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        self.sock.bind(parse_address(bind))
        self._seq = 0

    @property
    def address(self) -> Address:
        """The bound (ip, port); port 0 at construction picks a free one."""
        return self.sock.getsockname()[:2]

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _drain(self):
        """(data, source, receive time in s) of each waiting datagram, up to the limit."""
        for _ in range(self.max_packets_per_poll):
            try:
                data, source = self.sock.recvfrom(_RECV_BYTES)
            except BlockingIOError:
                return
            yield data, source[:2], self.clock_ns() * 1e-9


class TruckLink(_Endpoint):
    """The controller's end: commands out to ``truck``, states in from it alone.

    ``resync_after_s`` (default 0.5 s, the controller's ``stale_timeout_s``): after that
    long without a valid state a restarted truck's stream is taken back.
    """

    def __init__(
        self,
        truck: str | Address,
        *,
        bind: str | Address = ("0.0.0.0", 0),
        resync_after_s: float | None = 0.5,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        max_packets_per_poll: int = 1024,
        rcvbuf_bytes: int | None = None,
    ):
        super().__init__(bind, clock_ns, max_packets_per_poll, rcvbuf_bytes)
        self.truck = parse_address(truck)
        self.receiver = Receiver(TruckState, resync_after_s=resync_after_s, source=self.truck)
        self.last_sent: ForkCommand | None = None

    @property
    def rejected(self) -> dict[str, int]:
        return self.receiver.rejected

    def send_command(self, cmd: control.ForkCommand, stop: bool = False) -> ForkCommand:
        """Send ``cmd`` now (``stop``: as a stop command); returns the message sent."""
        msg = from_command(cmd, self._next_seq(), self.clock_ns(), stop=stop)
        self.sock.sendto(encode(msg), self.truck)
        self.last_sent = msg
        return msg

    def poll(self) -> list[tuple[TruckState, float]]:
        """The valid states waiting, oldest first, each with its receive time (s)."""
        out = []
        for data, source, t in self._drain():
            try:
                out.append((self.receiver.accept(data, t, source), t))
            except ProtocolError:
                continue  # counted in self.rejected
        return out


class CommandLink(_Endpoint):
    """The truck's end: commands in, states out, the command watchdog in between.

    ``peer``: accept commands only from there and send states there from the start; without
    it the first valid sender owns the stream (until ``resync_after_s`` of silence, default
    ``timeout_s``) and states go to the source of the last valid command.
    """

    def __init__(
        self,
        bind: str | Address,
        *,
        peer: str | Address | None = None,
        timeout_s: float = 0.2,
        resync_after_s: float | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        max_packets_per_poll: int = 1024,
        rcvbuf_bytes: int | None = None,
    ):
        super().__init__(bind, clock_ns, max_packets_per_poll, rcvbuf_bytes)
        self.peer = parse_address(peer) if peer is not None else None
        self.gate = CommandGate(timeout_s)
        self.receiver = Receiver(
            ForkCommand, resync_after_s=timeout_s if resync_after_s is None else resync_after_s, source=self.peer
        )
        self.reply_to: Address | None = self.peer

    @property
    def rejected(self) -> dict[str, int]:
        return self.receiver.rejected

    @property
    def watchdog(self) -> CommandWatchdog:
        return self.gate.watchdog

    def now(self) -> float:
        return self.clock_ns() * 1e-9

    def poll(self) -> ForkCommand | None:
        """Read what has arrived; the latest valid command so far (``None``: none yet).
        Whether to obey it is :meth:`setpoint`'s business."""
        for data, source, t in self._drain():
            try:
                msg = self.receiver.accept(data, t, source)
            except ProtocolError:
                continue  # counted in self.rejected
            self.gate.receive(msg, t)
            if self.peer is None:
                self.reply_to = source
        return self.gate.command

    def tripped(self) -> bool:
        return self.gate.watchdog.tripped(self.now())

    def setpoint(self, tilt_now: float) -> Setpoint:
        """Lift, tilt reference and drive to apply now, given the measured tilt (rad)."""
        return self.gate.setpoint(self.now(), tilt_now)

    def send_state(self, state: ForkState, status: TruckStatus = TruckStatus(0)) -> TruckState | None:
        """Send a measured state (stamped now) to the peer, with the watchdog's bit added;
        ``None`` if there is no one to send to yet."""
        if self.reply_to is None:
            return None
        if self.tripped():
            status |= TruckStatus.COMMAND_WATCHDOG_TRIPPED
        msg = from_fork_state(state, self._next_seq(), self.clock_ns(), status)
        self.sock.sendto(encode(msg), self.reply_to)
        return msg
