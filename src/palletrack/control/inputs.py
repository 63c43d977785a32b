"""What the controller accepts as input: one clock, stamped states and frames.

Everything is judged on the controller's own monotonic clock (``now`` of each step):
``ForkState.stamp`` and ``Frame.stamp`` are times on that clock (receive time, or a frame's
capture time translated to it by the driver). The truck's own clock (``truck_stamp``) is
never compared with it.

A state or frame is **rejected** (not used; the reason is reported) when its stamp is not
finite, lies in the future, is not newer than the previous one (replayed, duplicated,
reordered), or — for frames — is older than ``max_frame_age`` on arrival, or is the very
same image as the previous frame (a frozen camera repeats its last image with new
stamps; real depth noise never repeats). With several sensors each other sensor's frames
are judged on their own stream the same way (:meth:`InputGate.other_frame`): a frozen or
stale one is left out of the estimate (which names it missing). Rejections feed the watchdogs: a stream that only
delivers rejected data goes stale and the controller halts, naming the last rejection.

A **malformed** frame (not an array of float points shaped (H, W, 3) or (N, 3)) is a
broken driver, not bad luck: the controller halts on it.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..kinematics import ForkState
from ..tracking.frame import Frame

__all__ = ["InputGate", "SwitchDebouncer", "malformed_frame"]

_FUTURE_SLACK = 1e-6  # s: a stamp this much ahead of now is rounding, not the future


def malformed_frame(frame: object) -> str | None:
    """Why ``frame`` cannot be a camera frame at all, or None."""
    if not isinstance(frame, Frame):
        return f"expected a Frame, got {type(frame).__name__}"
    p = frame.points_C
    if not isinstance(p, np.ndarray):
        return f"points_C is {type(p).__name__}, not a numpy array"
    if p.dtype.kind != "f":
        return f"points_C has dtype {p.dtype}, expected float"
    if not ((p.ndim == 3 or p.ndim == 2) and p.shape[-1] == 3):
        return f"points_C has shape {p.shape}, expected (H, W, 3) or (N, 3)"
    return None


def _fingerprint(points: np.ndarray) -> bytes:
    flat = points.reshape(-1)
    step = max(1, flat.size // 4096)
    return hashlib.blake2b(np.ascontiguousarray(flat[::step]).tobytes(), digest_size=16).digest()


@dataclass
class InputGate:
    """Checks stamps and order of states and frames (see module doc)."""

    max_frame_age: float
    last_state_stamp: float = -math.inf
    last_frame_stamp: float = -math.inf
    _last_print: bytes | None = None
    # several sensors: per sensor, its newest frame's (stamp, fingerprint, verdict)
    _sensor_frames: dict = field(default_factory=dict)

    def state(self, state: ForkState, now: float) -> tuple[ForkState | None, str | None]:
        """The state stamped on the controller clock (receive time ``now`` if it has no
        stamp), or a rejection reason."""
        if state.stamp is None:
            state = replace(state, stamp=now)
        st = state.stamp
        if not math.isfinite(st):
            return None, f"truck state with a non-finite stamp {st}"
        if st > now + _FUTURE_SLACK:
            return None, f"truck state stamped {st - now:.3f} s in the future"
        if st <= self.last_state_stamp:
            return None, f"truck state not newer than the last one (stamp {st:.3f} <= {self.last_state_stamp:.3f})"
        self.last_state_stamp = st
        return state, None

    def frame(self, frame: Frame, now: float) -> str | None:
        """None if the frame is accepted, else why it was rejected."""
        st = frame.stamp
        why = self._stamp_problem("camera", st, now)
        if why is not None:
            return why
        if st <= self.last_frame_stamp:
            return f"camera frame not newer than the last one (stamp {st:.3f} <= {self.last_frame_stamp:.3f})"
        fp = _fingerprint(frame.points_C)
        self.last_frame_stamp = st
        if fp == self._last_print:
            self._sensor_frames[frame.sensor] = (st, fp, "camera frame identical to the previous one (camera frozen)")
            return self._sensor_frames[frame.sensor][2]
        self._last_print = fp
        self._sensor_frames[frame.sensor] = (st, fp, None)
        return None

    def _stamp_problem(self, who: str, st: float, now: float) -> str | None:
        """A frame stamp that is not finite, in the future or too old on arrival."""
        if not math.isfinite(st):
            return f"{who} frame with a non-finite stamp {st}"
        if st > now + _FUTURE_SLACK:
            return f"{who} frame stamped {st - now:.3f} s in the future"
        if now - st > self.max_frame_age:
            return f"{who} frame {now - st:.3f} s old (limit {self.max_frame_age:.3f} s)"
        return None

    def other_frame(self, frame: Frame, now: float) -> str | None:
        """Another sensor's frame delivered with the main one (several sensors): None if it
        may be used, else why not. Its own stream is judged: not older than its newest frame
        already seen (one that rides along again keeps the verdict it had), not too old, and
        not the very image of its previous frame (a frozen sensor)."""
        st = frame.stamp
        why = self._stamp_problem(frame.sensor, st, now)
        if why is not None:
            return why
        seen = self._sensor_frames.get(frame.sensor)
        if seen is not None and st == seen[0]:
            return seen[2]  # the same frame again
        if seen is not None and st < seen[0]:
            return f"{frame.sensor} frame older than its newest (stamp {st:.3f} < {seen[0]:.3f})"
        fp = _fingerprint(frame.points_C)
        why = f"{frame.sensor} frame identical to its previous one (sensor frozen)" if seen is not None and fp == seen[1] else None
        self._sensor_frames[frame.sensor] = (st, fp, why)
        return why


@dataclass
class SwitchDebouncer:
    """The heel limit switch as the controller believes it: a new raw reading counts once
    it has held for ``hold_s`` (by state stamps). Starts at the first reading."""

    hold_s: float
    value: bool | None = None
    _candidate: bool | None = None
    _since: float = 0.0

    def update(self, raw: bool, stamp: float) -> bool:
        if self.value is None:
            self.value = raw
        if raw == self.value:
            self._candidate = None
        elif self._candidate != raw:
            self._candidate, self._since = raw, stamp
        if self._candidate is not None and stamp - self._since >= self.hold_s - 1e-9:
            self.value, self._candidate = raw, None
        return self.value
