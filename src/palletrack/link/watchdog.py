"""Truck side of the link, pure: the command watchdog and what the truck applies.

:class:`CommandWatchdog` is a latch fed with the receive times of valid commands:

- it starts **tripped** (the truck has not been armed yet);
- a valid command with the stop flag set (or phase DONE/HALTED) **arms** it; a command
  that asks for motion does not: it re-arms only on a stop, so motion never resumes by
  itself after a link loss or at start-up, the controller must ask for a stop first;
- armed, it **trips** once ``timeout_s`` passes without a valid command (judged at the next
  ``tripped(now)`` or, if that comes first, at the next command's receive time, so a late
  motion command cannot slip through a gap nobody polled);
- valid commands keep the link alive whether or not they re-arm; invalid packets never
  reach it.

:class:`CommandGate` applies the protocol's rules to the latest valid command: zero lift
and drive and the tilt held where it was when the hold began, while the watchdog is
tripped, the command says stop (or DONE/HALTED), or there is no command yet.
"""

from __future__ import annotations

from dataclasses import dataclass

from .messages import ForkCommand

__all__ = ["CommandWatchdog", "CommandGate", "Setpoint"]

_ROUNDING = 1e-9  # s: times come from a ns clock as floats; a gap of the timeout minus rounding trips


class CommandWatchdog:
    """Whether the truck may move, from the receive times (truck's clock, s) of valid
    commands. ``tripped(now)`` is what ``COMMAND_WATCHDOG_TRIPPED`` reports."""

    def __init__(self, timeout_s: float = 0.2):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.timeout_s = timeout_s
        self.last_valid: float | None = None
        self.armed = False
        self.trips = 0  # armed -> tripped transitions
        self.tripped_at: float | None = None  # time of the last trip (last command + timeout)

    def feed(self, receive_time: float, stop: bool) -> None:
        """One valid command received at ``receive_time``; ``stop``: it stops motion."""
        if self.last_valid is not None and receive_time < self.last_valid:
            raise ValueError(f"receive time went backwards: {receive_time} < {self.last_valid}")
        self._expire(receive_time)
        self.last_valid = receive_time
        if stop:
            self.armed = True

    def tripped(self, now: float) -> bool:
        self._expire(now)
        return not self.armed

    def reason(self, now: float) -> str | None:
        """Why the watchdog holds the truck at ``now`` (``None`` when armed)."""
        if not self.tripped(now):
            return None
        if self.last_valid is None:
            return "no valid command received yet"
        if self.tripped_at is None:
            return "not armed yet: waiting for a stop command"
        age = now - self.last_valid
        if age >= self.timeout_s - _ROUNDING:
            return f"no valid command for {age:.3f} s (timeout {self.timeout_s:.3f} s)"
        return f"tripped at {self.tripped_at:.3f} s; waiting for a stop command to re-arm"

    def _expire(self, now: float) -> None:
        if self.armed and now - self.last_valid >= self.timeout_s - _ROUNDING:
            self.armed = False
            self.trips += 1
            self.tripped_at = self.last_valid + self.timeout_s


@dataclass(frozen=True)
class Setpoint:
    """What the truck applies now (m/s, rad, m/s); ``holding``: zero lift and drive, tilt
    held; ``reason`` says why."""

    lift_velocity: float
    tilt_reference: float
    drive_velocity: float
    holding: bool
    reason: str | None = None


class CommandGate:
    """The truck's rules for the latest valid command. Pure: times are passed in."""

    def __init__(self, timeout_s: float = 0.2):
        self.watchdog = CommandWatchdog(timeout_s)
        self.command: ForkCommand | None = None
        self._held_tilt: float | None = None

    def receive(self, cmd: ForkCommand, receive_time: float) -> None:
        """A command the stream accepted (never an invalid packet)."""
        self.watchdog.feed(receive_time, cmd.stops_motion)
        self.command = cmd

    def setpoint(self, now: float, tilt_now: float) -> Setpoint:
        reason = self.watchdog.reason(now)
        cmd = self.command
        if reason is None:
            if cmd.stop:
                reason = "stop flag"
            elif cmd.stops_motion:
                reason = f"phase {cmd.phase.name}"
        if reason is not None:
            if self._held_tilt is None:
                self._held_tilt = tilt_now
            return Setpoint(0.0, self._held_tilt, 0.0, holding=True, reason=reason)
        self._held_tilt = None
        return Setpoint(cmd.lift_velocity, cmd.tilt_reference, cmd.drive_velocity, holding=False)
