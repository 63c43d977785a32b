"""A short history of truck states, to know the fork's pose at a camera frame's time.

A frame captured at ``t`` must be tracked with the fork state at ``t``, not with the newest
state: on a truck, a frame 100 ms old while the fork tilts at 3 deg/s is 0.3 deg off, more
than the controller's 0.25 deg threshold. :meth:`StateHistory.at` interpolates **linearly**
between the two states whose receive stamps bracket ``t`` (reach, fork height, tilt,
odometry; the limit switch is taken from the state at or before ``t``). Linear interpolation
is exact for a fork moving at constant rates, and between 50 Hz samples its error for a
smoothly accelerating tilt is at most ``dt**2 / 8 * |tilt''|`` (tested).

Slightly past the newest state (a frame can be newer than the last state received), the
last two states are extrapolated linearly for at most ``max_extrapolation_s``; older than
the oldest kept state, or further ahead, there is no answer (``None``).

With ``smoothing_s`` > 0 the reach and the fork height at ``t`` are instead read off a
least-squares line through the readings stamped in the ``smoothing_s`` up to ``t``: a
reading's noise is averaged out (to about 2/sqrt(n) of it over n readings), a carriage
moving at a constant rate is followed exactly. Only readings up to ``t`` count, so that a
frame's state does not depend on when the frame arrived (a replay gives the same). Both place each sensor's
points (a camera on the chassis against one on the mast); their readings' noise moved the
one's points against the other's by a reading's noise (bench/load_shift.py). The tilt
and the odometry stay interpolated: the tilt changes its rate within a fraction of a
second while the fork aligns, where a line over 0.2 s would lag.

:meth:`StateHistory.settled` reads the tilt too off such a line, over a longer window: for
the start frame, whose state every later estimate is measured against (its reading's noise
is frozen into the reference for the whole descent), taken while the fork stands still.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import replace

from ..kinematics import ForkState

__all__ = ["StateHistory"]


def _lerp(a: ForkState, b: ForkState, t: float) -> ForkState:
    span = b.stamp - a.stamp
    w = (t - a.stamp) / span if span > 0 else 1.0
    return ForkState(
        reach=a.reach + w * (b.reach - a.reach),
        fork_height=a.fork_height + w * (b.fork_height - a.fork_height),
        tilt=a.tilt + w * (b.tilt - a.tilt),
        limit_switch=a.limit_switch if w < 1.0 else b.limit_switch,
        odometry=a.odometry + w * (b.odometry - a.odometry),
        stamp=t,
    )


_EDGE = 1e-6


def _line_at(states: list[ForkState], t: float, field: str) -> float:
    """The least-squares line through ``field`` of the states (by stamp), at ``t``."""
    ts = [s.stamp for s in states]
    mt = sum(ts) / len(ts)
    ys = [getattr(s, field) for s in states]
    my = sum(ys) / len(ys)
    sxx = sum((x - mt) ** 2 for x in ts)
    slope = sum((x - mt) * (y - my) for x, y in zip(ts, ys)) / sxx if sxx > 0 else 0.0
    return my + slope * (t - mt)


class StateHistory:
    """States by receive stamp (controller clock), kept for ``span_s`` behind the newest."""

    def __init__(self, span_s: float = 1.0, max_extrapolation_s: float = 0.05, smoothing_s: float = 0.0):
        if not (span_s > 0 and max_extrapolation_s >= 0 and 0 <= smoothing_s <= span_s):
            raise ValueError("span_s must be > 0, max_extrapolation_s >= 0 and 0 <= smoothing_s <= span_s")
        self.span_s = span_s
        self.max_extrapolation_s = max_extrapolation_s
        self.smoothing_s = smoothing_s
        self._states: deque[ForkState] = deque()
        self._stamps: deque[float] = deque()

    def __len__(self) -> int:
        return len(self._states)

    @property
    def newest(self) -> ForkState | None:
        return self._states[-1] if self._states else None

    @property
    def span(self) -> float:
        """Seconds between the oldest and the newest state kept (0 with fewer than two)."""
        return self._stamps[-1] - self._stamps[0] if len(self._stamps) > 1 else 0.0

    def add(self, state: ForkState) -> None:
        """Append a state; its ``stamp`` must be finite and newer than the newest kept."""
        if state.stamp is None or not math.isfinite(state.stamp):
            raise ValueError("a state in the history needs a finite stamp")
        if self._stamps and state.stamp <= self._stamps[-1]:
            raise ValueError(f"state stamp {state.stamp:.6f} not newer than {self._stamps[-1]:.6f}")
        self._states.append(state)
        self._stamps.append(state.stamp)
        while self._stamps[0] < state.stamp - self.span_s and len(self._states) > 2:
            self._states.popleft()
            self._stamps.popleft()

    def mean_reach(self, t: float, half_window: float) -> float | None:
        """The mean of the reach readings stamped within ``half_window`` of ``t`` (None with
        fewer than two): a reading's noise averaged out, the carriage's real motion kept
        (it moves smoothly; a few mm when the truck starts to reverse)."""
        lo = bisect.bisect_left(self._stamps, t - half_window)
        hi = bisect.bisect_right(self._stamps, t + half_window)
        if hi - lo < 2:
            return None
        return sum(self._states[k].reach for k in range(lo, hi)) / (hi - lo)

    def at(self, t: float) -> ForkState | None:
        """The fork state at ``t`` (controller clock), or None if the history cannot say."""
        state = self._interpolated(t)
        if state is None or self.smoothing_s <= 0:
            return state
        near = self._window(t, self.smoothing_s)
        if len(near) < 3:
            return state
        return replace(state, reach=_line_at(near, t, "reach"), fork_height=_line_at(near, t, "fork_height"))

    def settled(self, t: float, window_s: float) -> ForkState | None:
        """The state at ``t`` with the reach, fork height and tilt read off least-squares
        lines through the readings of the ``window_s`` up to ``t`` (``at(t)`` with fewer
        than three): the start frame's state, the fork standing still, a reading's noise
        averaged to about 2/sqrt(n) of it (a fork moving at constant rates followed exactly)."""
        state = self._interpolated(t)
        if state is None:
            return None
        near = self._window(t, window_s)
        if len(near) < 3:
            return self.at(t)
        return replace(state, reach=_line_at(near, t, "reach"), fork_height=_line_at(near, t, "fork_height"),
                       tilt=_line_at(near, t, "tilt"))

    def _window(self, t: float, window_s: float) -> list[ForkState]:
        # the window's ends 1 us out: a recorded stamp (whole ns) and the controller's own (a float)
        # of a reading at an end land on the same side (replay gives the same state)
        lo = bisect.bisect_left(self._stamps, t - window_s - _EDGE)
        hi = bisect.bisect_right(self._stamps, t + _EDGE)
        return [self._states[k] for k in range(lo, hi)]

    def _interpolated(self, t: float) -> ForkState | None:
        n = len(self._states)
        if n == 0 or t < self._stamps[0]:
            return None
        if t >= self._stamps[-1]:
            if t - self._stamps[-1] > self.max_extrapolation_s:
                return None
            if n == 1 or t == self._stamps[-1]:
                return _lerp(self._states[-1], self._states[-1], t)
            return _lerp(self._states[-2], self._states[-1], t)
        i = bisect.bisect_right(self._stamps, t)  # stamps[i-1] <= t < stamps[i]
        return _lerp(self._states[i - 1], self._states[i], t)
