"""What the controller does with a finished tracking result (a mixin of
:class:`~palletrack.control.UnloadController`).

- The start result: tracking runs (or the controller halts: it cannot track).
- An update made for another phase than the current one is dropped; an invalid or too old
  estimate counts towards ``max_invalid_frames``, except an ``unjudged`` one (the load
  check must judge it and cannot): the fork stops and waits for a valid estimate, at most
  ``unjudged_timeout`` (:meth:`ResultHandling._waiting`).
- While withdrawing: the resting pallet's estimate is checked against its prior
  (:meth:`~palletrack.control.withdrawal.WithdrawalMonitor.check_estimate`).
- Else: the paper's rule (``tilt_reference = tilt at the frame + relative_tilt`` when
  ``|relative_tilt| > threshold``), touchdown, the roll and tilt-range guards, and the
  aligned frames that let the withdrawal begin.
"""

from __future__ import annotations

import math

import numpy as np

from ..tracking.estimate import TrackingEstimate
from ..tracking.surface import SurfaceEstimate
from . import fast
from .command import ForkCommand, Phase
from .intake import ACTIVE
from .memory import StepInfo
from .tracking_runner import TrackingResult

__all__ = ["ResultHandling", "REACH_WINDOW", "WAIT_START", "WAIT_END"]

#: How the events of a wait for the load check begin (experiments.records.load_check_wait).
WAIT_START, WAIT_END = "stopped: waiting for the load check", "the load check judges again"

#: Half-width of the window of reach readings averaged around a frame's stamp (s): 7 readings
#: at 50 Hz; states after the frame are in by the time its estimate comes back.
REACH_WINDOW = 0.06


class ResultHandling:
    """Tracking results of the controller (uses its ``params``, ``mem``, ``runner``,
    ``phase``, ``adjusts_tilt``, ``needs_tracking``, tilt range and ``_halt``/``_event``)."""

    def _tracking_needed(self) -> bool:
        if not self.needs_tracking or self.phase not in ACTIVE:
            return False
        return self.phase is not Phase.WITHDRAWING or self.mem.withdrawal.anchor is not None

    def _on_result(self, info: StepInfo, now: float, r: TrackingResult) -> ForkCommand | None:
        m, p = self.mem, self.params
        job = r.job
        if isinstance(r.extra, SurfaceEstimate) and r.extra.valid and r.frame_stamp > m.surface_stamp:
            m.surface, m.surface_stamp, m.surface_height = r.extra, r.frame_stamp, job.state.fork_height
        if job.kind == "start":
            if r.error is not None:
                if self.needs_tracking:
                    return self._halt(info, r.error)
                self.runner = None  # the baseline only logs estimates
                return None
            m.tracking = True
            describe = getattr(r.started, "describe", None)  # the pallet's placement on the fork
            self._event(now, "tracking started" + (f" ({describe()})" if describe else ""))
            return None
        if r.estimate is None:
            return None  # an update queued behind a start that failed
        withdrawing_job = job.prior_T_o_pallet is not None
        if withdrawing_job != (self.phase is Phase.WITHDRAWING):
            return None  # made for another phase
        est = r.estimate
        info.estimates.append(est)
        info.estimate_stamps.append(r.frame_stamp)
        age = now - r.frame_stamp
        if est.unjudged and age <= p.max_frame_age and self.needs_tracking and not withdrawing_job:
            if m.unjudged_since is None:
                m.unjudged_since = now
                self._event(now, f"{WAIT_START} ({est.reason})")
            m.unjudged_reason = est.reason
            return None  # as an invalid one, it neither counts as aligned nor breaks the count
        if not est.valid or age > p.max_frame_age:
            m.invalid_frames += 1
            why = est.reason if not est.valid else f"estimate {age:.3f} s old when it arrived"
            if self.needs_tracking and m.invalid_frames > p.max_invalid_frames:
                return self._halt(info, f"tracking invalid for {m.invalid_frames} consecutive frames (last: {why})")
            return None
        m.invalid_frames = 0
        if m.unjudged_since is not None:
            self._event(now, f"{WAIT_END} after {now - m.unjudged_since:.1f} s: going on")
            m.unjudged_since = None
        if est.surfaces == "pallet" and not m.load_moved:
            m.load_moved = True
            self._event(now, f"the load moved on its pallet ({math.degrees(est.load_shift):+.2f} deg off it): "
                             "tracking the pallet's own surfaces")
        if r.frame_stamp > m.rate_stamp:
            if math.isfinite(m.rate_stamp):
                hz = 1.0 / (r.frame_stamp - m.rate_stamp)
                m.rate_hz = hz if m.rate_hz == 0.0 else 0.7 * m.rate_hz + 0.3 * hz
            m.rate_stamp = r.frame_stamp
        if withdrawing_job:
            reason = (m.withdrawal.check_estimate(est, job.prior_T_o_pallet, self._reach_offset(r.frame_stamp, job.state))
                      if self.needs_tracking else None)
            if reason:
                return self._halt(info, f"withdrawal: {reason}")
            m.withdraw_ok_stamp = max(m.withdraw_ok_stamp, r.frame_stamp)
            return None
        m.estimate, m.estimate_stamp, m.estimate_state = est, r.frame_stamp, job.state
        if p.mode == "fast" and self.phase is Phase.ALIGNING:
            fast.record_pitch(p, m, r.frame_stamp, est.pallet_tilt_change)
        if not self.needs_tracking:
            return None
        if abs(est.relative_roll) > p.max_roll:
            return self._halt(
                info,
                f"pallet roll relative to the fork {math.degrees(est.relative_roll):.2f} deg exceeds "
                f"{math.degrees(p.max_roll):.2f} deg (the fork cannot roll)",
            )
        s = job.state  # the fork as it was when the frame was taken
        within = abs(est.relative_tilt) <= p.tilt_threshold
        if not m.touched and (not within or est.height_offset > p.witness_release):
            m.touched = True
            self._event(now, "touchdown seen by the tracker")
        if self.adjusts_tilt and not within:
            needed = s.tilt + est.relative_tilt
            lo, hi = self._tilt_lo - p.tilt_threshold, self._tilt_hi + p.tilt_threshold
            if not lo <= needed <= hi:
                return self._halt(
                    info,
                    f"the pallet needs a fork tilt of {math.degrees(needed):.2f} deg, beyond the truck's range "
                    f"[{math.degrees(self._tilt_lo):.1f}, {math.degrees(self._tilt_hi):.1f}] deg",
                )
            m.tilt_reference = float(np.clip(needed, self._tilt_lo, self._tilt_hi))
        # Aligned frames count only once released, and only while the fork stands still: on a
        # "down" surface the switch opens before the pallet has turned, and the lift's lag
        # carries the fork on down for a while after it is told to stop.
        if self.phase is Phase.ALIGNING and within and r.frame_stamp >= (m.align_since or math.inf):
            if m.aligned and abs(m.aligned[-1] - s.fork_height) > p.stall_min_motion:
                m.aligned.clear()
                m.aligned_poses.clear()
            m.aligned.append(s.fork_height)
            T = np.array(est.T_o_pallet, dtype=float)
            T[0, 3] += self._reach_offset(r.frame_stamp, s)
            m.aligned_poses.append((T, s.odometry))
        else:
            m.aligned.clear()
            m.aligned_poses.clear()
        return None

    def _waiting(self, info: StepInfo, now: float) -> tuple[bool, ForkCommand | None]:
        """Whether the fork stands still waiting for the load check (an ``unjudged``
        estimate came, no valid one since), and the halt once it waited ``unjudged_timeout``."""
        m, p = self.mem, self.params
        if m.unjudged_since is None or self.phase not in (Phase.LOWERING, Phase.ALIGNING):
            return False, None
        if now - m.unjudged_since > p.unjudged_timeout:
            return True, self._halt(info, f"the load check could not judge the estimates for {now - m.unjudged_since:.1f} s "
                                          f"(last: {m.unjudged_reason})")
        return True, None

    def _reach_offset(self, stamp: float, state) -> float:
        """How much to add to an estimate's x in o for its frame's reach reading's noise:
        the mean of the readings within ``REACH_WINDOW`` of the frame minus the reading the
        estimate was made with (0 when the history cannot say). The camera rides the reach
        carriage, so the reading's noise (1.9 mm in sweep runs 54 and 203) goes straight
        into the estimate's x; the carriage's real motion (+5.8 mm when the truck starts to
        reverse, sweep run 8 at 23702d1) is kept."""
        mean = self.history.mean_reach(stamp, REACH_WINDOW)
        return 0.0 if mean is None else mean - state.reach

    def _fresh_estimate(self, now: float) -> TrackingEstimate | None:
        m = self.mem
        if m.estimate is None or now - m.estimate_stamp > self.params.max_frame_age + self.params.camera_timeout:
            return None
        return m.estimate
