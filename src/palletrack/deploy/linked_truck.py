"""The truck-sim's 50 Hz tick: :class:`LinkedTruck`, the controller's seat in
:func:`palletrack.sim.run_episode` filled by the link (pacing, state out, commands in, the
watchdog's hold, the camera's instants, the episode's end)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np

from ..control import ForkCommand, Phase
from ..link import CommandLink
from ..link.convert import to_control_phase
from .clock import LOOP_NICE, ScaledClock, raise_loop_priority
from .sim_camera import CameraPublisher

if TYPE_CHECKING:
    from .truck_sim import TruckSimOptions

__all__ = ["LinkedTruck", "LinkStats"]


@dataclass
class _Trip:
    last_command_at: float  # truck clock (s)
    tripped_at: float  # last command + timeout
    hold_applied_at: float  # start of the first tick that applied the hold
    sim_t: float
    fork_height_at_hold: float  # true (m)
    chassis_x_at_hold: float
    fork_height_after_s: float = float("nan")  # true, one second (sim) later (or at the end): the lift's lag
    chassis_x_after_s: float = float("nan")

    def settle(self, log_ep) -> None:
        """Fill in where the fork and chassis were one second after the hold, from the log."""
        i = min(int(np.searchsorted(log_ep.t, self.sim_t + 1.0)), len(log_ep.t) - 1)
        self.fork_height_after_s = float(log_ep.truth["fork_height"][i])
        self.chassis_x_after_s = float(log_ep.truth["chassis_x"][i])


@dataclass
class LinkStats:
    lags_s: list[float] = field(default_factory=list)
    work_s: list[float] = field(default_factory=list)  # clock time a tick spent not waiting (physics + link)
    trips: list[_Trip] = field(default_factory=list)
    first_command_at: float | None = None
    armed_at: float | None = None
    states_sent: int = 0
    slips: int = 0  # ticks late by more than max_lag_s before the truck was armed (clock restarted)


class LinkedTruck:
    """The controller's seat in :func:`palletrack.sim.run_episode`, filled by the link: each
    ``step`` paces to the clock, sends the state, takes the commands, and returns what the
    truck applies (phase: the remote controller's as last received)."""

    def __init__(self, env, link: CommandLink, clock: ScaledClock, cameras: list[CameraPublisher],
                 opts: TruckSimOptions, log: Callable[[str], None]):
        self.env = env
        self.link = link
        self.clock = clock
        self.cameras = cameras  # each captured at its own rate, first at t = 0
        self.opts = opts
        self.log = log
        self.stats = LinkStats()
        self.events: list[tuple[float, str]] = []
        self.t0: float | None = None  # clock time of sim t = 0
        self._next_cam = [0.0] * len(cameras)
        self._phase = Phase.IDLE
        self._holding_for_watchdog = False
        self.reason: str | None = None
        self.behind = False
        self._work_from: float | None = None  # when the previous tick stopped waiting

    def _event(self, t: float, text: str) -> None:
        self.events.append((t, text))
        self.log(f"{t:8.3f} s  {text}")

    def step(self, t: float, state, frame) -> ForkCommand:
        clock, link, opts = self.clock, self.link, self.opts
        if self.t0 is None:
            # the render thread exists by now and keeps the normal priority
            prio = "raised" if raise_loop_priority() else f"normal (nice {LOOP_NICE} not permitted)"
            self.t0 = clock.now() - t
            self._event(t, f"paced to the clock from here (rate factor {clock.rate_factor:g}, loop priority {prio})")
        entered = clock.now()
        target = self.t0 + t
        clock.sleep_until(target, link.fileno(), link.poll)  # commands stamped as they arrive
        now = clock.now()
        if self._work_from is not None:  # the previous tick's work: its step's tail and the physics since
            self.stats.work_s.append(entered - self._work_from)
        self._work_from = now
        lag = now - target
        if lag > opts.max_lag_s and self.stats.armed_at is None:
            # nothing moves before the controller has armed the truck: start the clock again
            self.t0 += lag
            self.stats.slips += 1
            lag = 0.0
        self.stats.lags_s.append(lag)
        if lag > opts.max_lag_s and not self.behind:
            self.behind = True
            return self._end(t, Phase.HALTED, f"truck-sim cannot keep up: tick {lag * 1000:.0f} ms late "
                             f"(limit {opts.max_lag_s * 1000:.0f} ms)")
        if state is not None and link.send_state(state) is not None:
            self.stats.states_sent += 1
        for k, camera in enumerate(self.cameras):
            if t + 1e-9 >= self._next_cam[k]:
                camera.capture(self.env.physics.data, clock.ns())
                self._next_cam[k] += camera.period
        cmd = link.poll()
        sp = link.setpoint(self.env.physics.tilt())
        wd = link.watchdog
        if cmd is not None and self.stats.first_command_at is None:
            self.stats.first_command_at = now
            self._event(t, f"first valid command from {link.reply_to[0]}:{link.reply_to[1]}")
        if wd.armed and self.stats.armed_at is None:
            self.stats.armed_at = now
            self._event(t, "watchdog armed (stop command received)")
        tripped_now = wd.tripped_at is not None and not wd.armed
        if tripped_now and not self._holding_for_watchdog:
            self._holding_for_watchdog = True
            ph = self.env.physics
            self.stats.trips.append(_Trip(wd.last_valid, wd.tripped_at, now, t, ph.fork_height(), ph.chassis_x()))
            self._event(t, f"watchdog tripped: {wd.reason(now)}; lift and drive stopped, tilt held")
        elif not tripped_now and self._holding_for_watchdog:
            self._holding_for_watchdog = False
            self._event(t, "watchdog re-armed")
        if cmd is not None:
            phase = to_control_phase(cmd.phase)
            if phase is not self._phase:
                self._event(t, f"controller phase {phase.value}")
                self._phase = phase
            if phase is Phase.DONE:
                return self._end(t, Phase.DONE, None, sp.tilt_reference)
            if phase is Phase.HALTED:
                return self._end(t, Phase.HALTED, "the controller halted (its reason is in its own log)", sp.tilt_reference)
        if self.stats.first_command_at is None and now - self.t0 > opts.connect_timeout_s:
            return self._end(t, Phase.HALTED, f"no valid command from a controller within {opts.connect_timeout_s:.0f} s")
        if wd.last_valid is not None and now - wd.last_valid > opts.link_lost_s:
            return self._end(t, Phase.HALTED, f"link lost: no valid command for {now - wd.last_valid:.1f} s")
        return ForkCommand(lift_velocity=sp.lift_velocity, tilt_reference=sp.tilt_reference,
                           drive_velocity=sp.drive_velocity, phase=self._phase)

    def _end(self, t: float, phase: Phase, reason: str | None, tilt: float | None = None) -> ForkCommand:
        if reason is not None:
            self.reason = reason if self.reason is None else self.reason
            self._event(t, f"episode ends: {reason}")
        else:
            self._event(t, "episode ends: the controller is done")
        held = self.env.physics.tilt() if tilt is None else tilt
        return ForkCommand.hold(held, phase, self.reason)

