"""Withdrawal: the fork backs out along its own line, bounded and watched.

The target is the line through the heel at the start with the fork's tilt then
(``h0 + w * tan(tilt0)`` for a withdrawn length ``w`` by odometry; positive tilt = tips
down, so backing out goes up). What is watched, every truck state:

- **distance**: DONE at ``insertion * cos(tilt0) + clear_margin``; the bound is that plus
  ``withdraw_distance_tolerance``; odometry going the wrong way by the tolerance halts;
- **time**: ``withdraw_time_factor * bound / speed + 2 s``;
- **odometry against the command**: reverse commanded but odometry not advancing 5 mm in
  ``odometry_stall_timeout`` (frozen odometry, or the truck is blocked), or advancing
  faster than ``(1 + odometry_speed_tolerance)`` times the commanded speed;
- **the limit switch** closing again (the load bears on the heel).

And every camera frame, the pallet: it now rests on the surface, so its predicted pose is
its last estimated pose before withdrawal, fixed in the world, seen from a chassis that
moved by the odometry since (:meth:`WithdrawalMonitor.prior`). The tracker registers the
frame around that prediction; the difference along x of o between estimate and prediction
says who is wrong. It needs no zero: the anchor (the mean of the aligned estimates, made
around the fork-carried prediction) and the withdrawal's estimates (around the resting
prior) agree within the noise -- the same ALIGNING frame registered both ways differs by
-0.7..+1.2 mm in paper-truck-3 and -0.5..+0.6 mm in paper-truck-2 (bare deck), the first
withdrawal estimates lie within 2.3 mm of the anchor:

- the pallet **closer** to the truck than predicted by more than ``withdraw_drag_halt`` in
  ``VOTES[0]`` of the last ``VOTES[1]`` estimates: it follows the fork (drag starting), or
  odometry over-reports. One estimate is not enough: the threshold is a few times the
  estimate's noise. Nor is one far past it: with odometry under-reporting the prior drifts
  off the pallet and registration can lock onto the next deck board (estimates 112-121 mm
  "closer" in paper-truck-2 with ``odometry_scale=0.5``);
- **further** than predicted by more than ``withdraw_odometry_disagreement`` (tens of times
  the noise), at once: the truck moved more than odometry says (odometry frozen or slipping).

Measured (the sweep's fault-free false alarm, ``tests/test_withdrawal.py``): with 3.8 mm
depth noise at 28.6 Hz one estimate's offset scatters by about 1.5 mm, single ones reach
4-5 mm; a single first estimate as a zero (+2.0 mm there) and a single estimate past
4 mm halted a run 0.5 s into its withdrawal with 0.6 mm of true drag.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from ..kinematics import ForkState, se3
from ..tracking.estimate import TrackingEstimate
from .params import ControllerParams

__all__ = ["WithdrawalMonitor"]

_MIN_PROGRESS = 0.005  # m of odometry that count as "advancing"
_SPEED_WINDOW = 0.4  # s over which odometry speed is judged
VOTES = (2, 3)  # halt when this many of the last so many estimates are past a threshold


class WithdrawalMonitor:
    def __init__(
        self,
        params: ControllerParams,
        insertion: float,
        t0: float,
        state0: ForkState,
        anchor: tuple[np.ndarray, float] | None,
    ):
        """``anchor``: (estimated T_o_pallet, odometry at that estimate's frame), or None
        when there is no tracker (the baseline): then only the truck state is watched."""
        p = self.params = params
        self.t0 = t0
        self.odo0 = state0.odometry
        self.h0 = state0.fork_height
        self.tilt0 = state0.tilt
        self.anchor = anchor
        self.done_distance = insertion * math.cos(self.tilt0) + p.clear_margin
        self.distance_bound = self.done_distance + p.withdraw_distance_tolerance
        self.time_bound = p.withdraw_time_factor * self.distance_bound / p.withdraw_speed + 2.0
        self._progress_ref = (t0, 0.0)
        self._speed: deque[tuple[float, float, float]] = deque()  # (t, withdrawn, commanded speed)
        # per recent estimate: its x offset from the prior (m) and its side (-1 closer, +1 further, 0 within)
        self._recent: deque[tuple[float, int]] = deque(maxlen=VOTES[1])

    def withdrawn(self, s: ForkState) -> float:
        """Odometry travel backwards since the start (m)."""
        return self.odo0 - s.odometry

    def target_height(self, withdrawn: float) -> float:
        return self.h0 + max(withdrawn, 0.0) * math.tan(self.tilt0)

    def check_state(self, now: float, s: ForkState, speed: float) -> str | None:
        """A reason to halt from the truck state (``speed``: the reverse speed commanded
        now, m/s), or None."""
        p = self.params
        w = self.withdrawn(s)
        if now - self.t0 > self.time_bound:
            return (
                f"withdrawal took {now - self.t0:.1f} s, more than its bound {self.time_bound:.1f} s "
                f"(odometry says {w:.3f} of {self.done_distance:.3f} m)"
            )
        if w > self.distance_bound:
            return f"odometry says {w:.3f} m withdrawn, beyond the bound {self.distance_bound:.3f} m"
        if w < -p.withdraw_distance_tolerance:
            return f"odometry says the truck moved {-w:.3f} m forward while reversing"
        if s.limit_switch:
            return "limit switch closed again while withdrawing: the load bears on the fork"
        t_ref, w_ref = self._progress_ref
        if w - w_ref >= _MIN_PROGRESS:
            self._progress_ref = (now, w)
        elif now - t_ref > p.odometry_stall_timeout:
            return (
                f"reverse commanded at {speed:.2f} m/s but odometry moved {1000 * (w - w_ref):.1f} mm "
                f"in {now - t_ref:.2f} s (odometry frozen, or the truck is blocked)"
            )
        sp = self._speed
        sp.append((now, w, speed))
        while sp and now - sp[0][0] > _SPEED_WINDOW:
            sp.popleft()
        if len(sp) >= 2 and sp[-1][0] - sp[0][0] >= 0.75 * _SPEED_WINDOW:
            rate = (sp[-1][1] - sp[0][1]) / (sp[-1][0] - sp[0][0])
            # the drive lags its command: judge against the fastest command in the window
            limit = (1.0 + p.odometry_speed_tolerance) * max(v for _, _, v in sp)
            if rate > limit:
                return f"odometry advancing at {rate:.3f} m/s, faster than the drive can go ({limit:.3f} m/s)"
        return None

    def prior(self, odometry: float) -> np.ndarray | None:
        """Predicted pallet pose in o when the chassis odometry reads ``odometry``."""
        if self.anchor is None:
            return None
        T_o_pallet, odo_anchor = self.anchor
        # o moves with the chassis: a world-fixed point moves by -d in o when the chassis moves by d
        return se3.translation(-(odometry - odo_anchor), 0.0, 0.0) @ T_o_pallet

    def allowance(self, prior_T_o_pallet: np.ndarray) -> float:
        """How far odometry may have drifted at this prior (m): ``withdraw_odometry_drift``
        times the travel since the anchor (the prior sits that far from the anchor)."""
        if self.anchor is None:
            return 0.0
        travel = abs(float(prior_T_o_pallet[0, 3] - self.anchor[0][0, 3]))
        return self.params.withdraw_odometry_drift * travel

    def check_estimate(self, est: TrackingEstimate, prior_T_o_pallet: np.ndarray, reach_offset: float = 0.0) -> str | None:
        """A reason to halt from an estimate made around ``prior_T_o_pallet``, or None.
        ``reach_offset`` (m) is added to the estimate's x: the camera rides the reach
        carriage, so an estimate in o carries its frame's reach reading's noise; the
        controller passes the smoothed reading minus that reading (``results.py``)."""
        p = self.params
        dx = float(est.T_o_pallet[0, 3] + reach_offset - prior_T_o_pallet[0, 3])
        drift = self.allowance(prior_T_o_pallet)
        closer, further = p.withdraw_drag_halt + drift, p.withdraw_odometry_disagreement + drift
        side = -1 if dx < -closer else (1 if dx > further else 0)
        self._recent.append((dx, side))
        near = [o for o, sd in self._recent if sd != 1]  # a "further" outlier does not pull the mean
        if sum(sd == -1 for _, sd in self._recent) >= VOTES[0] and sum(near) / len(near) < -closer:
            return (
                f"the pallet is {1000 * -dx:.1f} mm closer to the truck than odometry puts it (limit "
                f"{1000 * closer:.1f} mm): it follows the fork (drag starting) or odometry over-reports"
            )
        if side == 1:
            return (
                f"the pallet is {1000 * dx:.1f} mm further from the truck than odometry puts it (limit "
                f"{1000 * further:.1f} mm): the truck moved more than odometry says (odometry frozen or slipping)"
            )
        return None
