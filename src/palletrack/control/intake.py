"""The controller's input intake: truck states and camera frames in, each judged and
stamped on the controller's clock (a mixin of :class:`~palletrack.control.UnloadController`).

A truck state passes the :class:`~palletrack.control.inputs.InputGate` (time, order),
must be finite and within the truck's joint ranges, goes into the state history and has
its limit switch debounced. A camera frame, well formed and not too old, is paired with the
fork state at its stamp and handed to the tracking runner: the first as the reference
("start"), the others as updates (around the resting pallet's prior while withdrawing).
With several sensors, the other sensors' frames delivered with it (``frame.others``) go
into the same job, each with the fork state at its own stamp.
A rejected input is counted by kind, its first rejection logged; an input that cannot be
believed halts.
"""

from __future__ import annotations

import math
from dataclasses import replace

from ..kinematics import ForkState
from ..tracking.frame import Frame
from ..tracking.multi import SensorFrame
from . import fast
from .command import ForkCommand, Phase
from .inputs import malformed_frame
from .memory import StepInfo
from .tracking_runner import TrackingJob

__all__ = ["InputIntake"]

_TILT_SLACK = math.radians(1.0)  # a tilt sensor may read a little past the mechanical stops
ACTIVE = (Phase.LOWERING, Phase.ALIGNING, Phase.WITHDRAWING)


class InputIntake:
    """Input handling of the controller (uses its ``params``, ``kin``, ``mem``, ``gate``,
    ``history``, ``switch``, ``runner``, ``phase``, ``needs_tracking`` and ``_halt``/``_event``)."""

    def _reject(self, now: float, kind: str, reason: str) -> None:
        m = self.mem
        m.last_rejection = reason
        n = m.rejections.get(kind, 0)
        m.rejections[kind] = n + 1
        if n == 0:
            self._event(now, f"rejected {kind}: {reason}")

    def _last_rejected(self) -> str:
        return f" (last rejected input: {self.mem.last_rejection})" if self.mem.last_rejection else ""

    def _take_state(self, info: StepInfo, now: float, state: ForkState) -> ForkCommand | None:
        stamped, reason = self.gate.state(state, now)
        if reason is not None:
            self._reject(now, "truck state", reason)
            return None
        if not stamped.is_finite():
            return self._halt(info, f"invalid truck state (non-finite values): {stamped}")
        problem = self._implausible(stamped)
        if problem:
            return self._halt(info, f"implausible truck state: {problem}")
        self.history.add(stamped)
        switch = self.switch.update(stamped.limit_switch, stamped.stamp)
        self.mem.last_state = replace(stamped, limit_switch=switch)
        return None

    def _implausible(self, s: ForkState) -> str | None:
        """A state outside the truck's joint ranges (with sensor slack) is not believed."""
        g = self.kin.geometry
        h_lo, h_hi = g.fork_height_range
        if not (h_lo - 0.05 <= s.fork_height <= h_hi + 0.05):
            return f"fork height {s.fork_height:.3f} m outside [{h_lo:.2f}, {h_hi:.2f}] m"
        if not (self._tilt_lo - _TILT_SLACK <= s.tilt <= self._tilt_hi + _TILT_SLACK):
            return (
                f"tilt {math.degrees(s.tilt):.2f} deg outside "
                f"[{math.degrees(self._tilt_lo):.1f}, {math.degrees(self._tilt_hi):.1f}] deg"
            )
        return None

    def _take_frame(self, info: StepInfo, now: float, frame: Frame) -> ForkCommand | None:
        m = self.mem
        problem = malformed_frame(frame)
        if problem is not None:
            if self.needs_tracking:
                return self._halt(info, f"malformed camera frame: {problem}")
            return None
        if self.runner is None or self.phase not in ACTIVE:
            return None
        reason = self.gate.frame(frame, now)
        if reason is not None:
            self._reject(now, "camera frame", reason)
            return None
        # the start frame, taken with the fork standing still: every estimate is measured
        # against its state, so its readings' noise is averaged out
        settle = self.params.start_settle if not m.start_submitted and frame.stamp <= (m.lowering_from or -math.inf) else 0.0
        state = self._state_at(frame.stamp, settle)
        if state is None:
            self._reject(now, "camera frame", f"no truck state at the frame's time {frame.stamp:.3f} s")
            return None
        m.last_frame_rx = now
        others = self._other_frames(now, frame, settle)
        fast_surface = (self.params.mode == "fast" and self.needs_tracking and self.phase is Phase.LOWERING
                        and not m.touched)
        extra = fast.surface_job(self.kin, frame, state) if fast_surface else None
        if not m.start_submitted:
            if self.phase is Phase.WITHDRAWING:
                return None  # nothing to compare with
            m.start_submitted = True
            self.runner.submit(TrackingJob(frame, state, "start", extra=extra, others=others), now)
            return None
        prior = m.withdrawal.prior(state.odometry) if m.withdrawal is not None else None
        if self.phase is Phase.WITHDRAWING and prior is None:
            return None
        self.runner.submit(TrackingJob(frame, state, "update", prior, extra, others), now)
        return None

    def _state_at(self, stamp: float, settle: float) -> ForkState | None:
        return self.history.settled(stamp, settle) if settle > 0 else self.history.at(stamp)

    def _other_frames(self, now: float, frame: Frame, settle: float) -> tuple[SensorFrame, ...]:
        """The other sensors' frames delivered with ``frame`` (several sensors), each paired
        with the fork state at its own stamp (``settle``: the start's, :meth:`_take_frame`);
        one the history cannot place is left out."""
        out = []
        for o in frame.others:
            problem = malformed_frame(o) or self.gate.other_frame(o, now)
            st = self._state_at(o.stamp, settle) if problem is None else None
            if st is None:
                self._reject(now, f"{o.sensor} frame", problem or f"no truck state at the frame's time {o.stamp:.3f} s")
                continue
            out.append(SensorFrame.of(o, st))
        return tuple(out)
