"""The unloading controller of the paper, with safe stops (pure core).

One object drives the simulator and a real truck alike: it sees only what a truck reports
(:class:`ForkState`) and what the camera gives (an organized or flat cloud in frame C), and
it returns a :class:`ForkCommand` every step.

Phases::

    IDLE -> LOWERING -> (switch off) -> ALIGNING -> WITHDRAWING -> DONE
                 \\______________________________________________/
                               any of them -> HALTED(reason)

- LOWERING: lower at constant speed; on every new camera frame update the tracker; when
  ``|relative_tilt| > threshold`` set ``tilt_reference = measured tilt + relative_tilt``
  (the paper's rule for imprecise hydraulics). Optionally hold the lift while the tilt
  moves (the staircase of the paper's real-truck plot).
- When the limit switch turns off, keep lowering ``release_extra_descent_m`` for clearance,
  then withdraw only once ``aligned_frames`` consecutive frames taken after that, with the
  fork standing still, say ``|relative_tilt|`` is below the threshold; until then keep
  re-aiming the tilt (ALIGNING: the paper's down-slope cases align after the switch).
- WITHDRAWING: the target is the line through the heel at that moment with the fork's
  current tilt; the truck reverses at constant speed; odometry gives the withdrawn length;
  a P controller (plus feed-forward) on height keeps the tines on the line. DONE once the
  tips are past the pallet's near face by ``clear_margin_m``.
- HALTED: zero lift and drive velocity, tilt held, and a reason. Never leaves HALTED.

The baseline :class:`NoTiltControl` (the paper's Cases 2 and 4) never moves the tilt: it
lowers until the switch turns off and withdraws along its fixed tilt line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..kinematics import ForkState, TruckKinematics
from ..tracking.estimate import TrackingEstimate
from .command import ForkCommand, Phase

__all__ = [
    "ControllerParams",
    "TrackerLike",
    "StepInfo",
    "UnloadController",
    "NoTiltControl",
    "make_controller",
]


_TILT_SLACK = math.radians(1.0)  # a tilt sensor may read a little past the mechanical stops


class TrackerLike(Protocol):
    """What the controller needs of a tracker (``palletrack.tracking.PalletTracker``)."""

    def start(self, points_C: np.ndarray, state: ForkState) -> None: ...

    def update(self, points_C: np.ndarray, state: ForkState) -> TrackingEstimate: ...


@dataclass(frozen=True)
class ControllerParams:
    """Controller settings in SI units and radians (see ``controller:`` in the config)."""

    tilt_threshold: float = math.radians(0.25)
    lower_speed: float = 0.05
    withdraw_speed: float = 0.10
    withdraw_kp: float = 2.0
    clear_margin: float = 0.10
    release_extra_descent: float = 0.015
    max_descent: float = 0.40
    stall_timeout: float = 3.0
    stall_min_motion: float = 0.003
    alternate_tilt_and_height: bool = False
    tilt_settle: float = math.radians(0.1)
    aligned_frames: int = 2
    max_invalid_frames: int = 5
    stale_timeout: float = 0.5
    camera_timeout: float = 1.0
    max_roll: float = math.radians(2.0)
    witness_height: float = 0.03
    witness_release: float = 0.003
    witness_timeout: float = 1.5
    timeout: float = 120.0

    @classmethod
    def from_config(cls, c) -> "ControllerParams":
        return cls(
            tilt_threshold=c.tilt_threshold,
            lower_speed=c.lower_speed_m_s,
            withdraw_speed=c.withdraw_speed_m_s,
            withdraw_kp=c.withdraw_kp,
            clear_margin=c.clear_margin_m,
            release_extra_descent=c.release_extra_descent_m,
            max_descent=c.max_descent_m,
            stall_timeout=c.stall_timeout_s,
            stall_min_motion=c.stall_min_motion_m,
            alternate_tilt_and_height=c.alternate_tilt_and_height,
            tilt_settle=c.tilt_settle,
            aligned_frames=c.aligned_frames_required,
            max_invalid_frames=c.max_invalid_frames,
            stale_timeout=c.stale_timeout_s,
            camera_timeout=c.camera_timeout_s,
            max_roll=c.max_roll,
            witness_height=c.witness_height_m,
            witness_release=c.witness_release_m,
            witness_timeout=c.witness_timeout_s,
            timeout=c.timeout_s,
        )


@dataclass
class StepInfo:
    """What the controller did in its last step, for logs and plots."""

    t: float
    phase: Phase
    estimate: TrackingEstimate | None = None  # a new estimate made this step, if any
    tilt_reference: float = float("nan")
    line_height_error: float = float("nan")  # withdrawal: target height - measured (m)
    withdrawn: float = 0.0  # withdrawal: odometry travel since it started (m)
    event: str | None = None


@dataclass
class _Memory:
    t0: float | None = None
    last_state: ForkState | None = None
    last_state_t: float = -math.inf
    last_cloud_t: float = -math.inf
    start_height: float | None = None
    tilt_reference: float | None = None
    invalid_frames: int = 0
    estimate: TrackingEstimate | None = None  # last valid estimate
    estimate_t: float = -math.inf
    tracking: bool = False
    release_height: float | None = None
    align_since: float | None = None
    aligned: list[float] = field(default_factory=list)  # fork heights of consecutive aligned frames
    stall_ref: tuple[float, float] | None = None  # (t, height) when the stall window began
    witness_since: float | None = None
    line: tuple[float, float, float] | None = None  # (odometry, height, tilt) at withdrawal start
    events: list[tuple[float, str]] = field(default_factory=list)


class UnloadController:
    """The paper's unloading controller. ``step(t, state, cloud_or_None) -> ForkCommand``.

    ``state`` may be ``None`` on steps without a new truck state; the controller then uses
    the last one until it is older than ``stale_timeout`` (judged by ``state.stamp`` when the
    truck gives one, else by the ``t`` of the step that delivered it), and halts after that.
    """

    adjusts_tilt = True
    needs_tracking = True
    name = "proposed"

    def __init__(self, params: ControllerParams, kinematics: TruckKinematics, tracker: TrackerLike | None):
        if self.needs_tracking and tracker is None:
            raise ValueError(f"{type(self).__name__} needs a tracker")
        self.params = params
        self.kin = kinematics
        self.tracker = tracker
        g = kinematics.geometry
        self._tilt_lo, self._tilt_hi = g.tilt_range
        self._h_lo = g.fork_height_range[0]
        # how far the tines reach into a carried pallet, along the fork
        self.insertion = g.tine_length - kinematics.pallet.heel_gap
        self.reset()

    # --- public -------------------------------------------------------------------------
    def reset(self) -> None:
        self.phase = Phase.IDLE
        self.halt_reason: str | None = None
        self.mem = _Memory()
        self.last_info: StepInfo | None = None

    @property
    def events(self) -> list[tuple[float, str]]:
        """(t, text) of every phase change and halt."""
        return self.mem.events

    def step(self, t: float, state: ForkState | None, cloud: np.ndarray | None) -> ForkCommand:
        m = self.mem
        if m.t0 is None:
            m.t0 = t
        info = StepInfo(t=t, phase=self.phase)
        self.last_info = info
        if self.phase in (Phase.HALTED, Phase.DONE):
            return self._hold(info)

        if state is not None:
            if not state.is_finite():
                return self._halt(info, f"invalid truck state (non-finite values): {state}")
            problem = self._implausible(state)
            if problem:
                return self._halt(info, f"implausible truck state: {problem}")
            m.last_state = state
            m.last_state_t = state.stamp if state.stamp is not None else t
        if m.last_state is None:
            if t - m.t0 > self.params.stale_timeout:
                return self._halt(info, f"no truck state received for {t - m.t0:.2f} s")
            return self._hold(info)
        if t - m.last_state_t > self.params.stale_timeout:
            return self._halt(info, f"truck state stale: last one {t - m.last_state_t:.2f} s old")
        if t - m.t0 > self.params.timeout:
            return self._halt(info, f"overall timeout after {t - m.t0:.1f} s in phase {self.phase.value}")
        s = m.last_state

        if self.phase is Phase.IDLE:
            m.start_height = s.fork_height
            m.tilt_reference = s.tilt
            m.stall_ref = (t, s.fork_height)
            m.last_cloud_t = t  # the camera clock starts with the descent
            self._set_phase(info, Phase.LOWERING, t)

        if cloud is not None:
            m.last_cloud_t = t
            halted = self._track(info, t, s, cloud)
            if halted is not None:
                return halted
        elif self._tracking_needed() and t - m.last_cloud_t > self.params.camera_timeout:
            return self._halt(info, f"no camera frame for {t - m.last_cloud_t:.2f} s")

        if self.phase is Phase.LOWERING:
            return self._lowering(info, t, s)
        if self.phase is Phase.ALIGNING:
            return self._aligning(info, t, s)
        if self.phase is Phase.WITHDRAWING:
            return self._withdrawing(info, t, s)
        raise AssertionError(f"unhandled phase {self.phase}")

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

    # --- tracking -----------------------------------------------------------------------
    def _tracking_needed(self) -> bool:
        return self.needs_tracking and self.phase in (Phase.LOWERING, Phase.ALIGNING)

    def _track(self, info: StepInfo, t: float, s: ForkState, cloud: np.ndarray) -> ForkCommand | None:
        """Feed a new frame to the tracker. Returns a command when the controller halts."""
        m = self.mem
        if self.tracker is None or self.phase not in (Phase.LOWERING, Phase.ALIGNING):
            return None
        if not m.tracking:
            try:
                self.tracker.start(cloud, s)
            except ValueError as exc:
                if self.needs_tracking:
                    return self._halt(info, f"tracking could not start: {exc}")
                self.tracker = None  # the baseline only logs the estimate
                return None
            m.tracking = True
            self._event(t, "tracking started")
            return None
        try:
            est = self.tracker.update(cloud, s)
        except (TypeError, ValueError) as exc:  # a malformed frame (shape, dtype) from the driver
            if self.needs_tracking:
                return self._halt(info, f"bad camera frame: {exc}")
            return None
        info.estimate = est
        if not est.valid:
            m.invalid_frames += 1
            if self.needs_tracking and m.invalid_frames > self.params.max_invalid_frames:
                return self._halt(
                    info, f"tracking invalid for {m.invalid_frames} consecutive frames (last: {est.reason})"
                )
            return None
        m.invalid_frames = 0
        m.estimate = est
        m.estimate_t = t
        if self.needs_tracking and abs(est.relative_roll) > self.params.max_roll:
            return self._halt(
                info,
                f"pallet roll relative to the fork {math.degrees(est.relative_roll):.2f} deg exceeds "
                f"{math.degrees(self.params.max_roll):.2f} deg (the fork cannot roll)",
            )
        within = abs(est.relative_tilt) <= self.params.tilt_threshold
        if self.adjusts_tilt and not within:
            ref = float(np.clip(s.tilt + est.relative_tilt, self._tilt_lo, self._tilt_hi))
            m.tilt_reference = ref
        # Aligned frames count only once released, and only while the fork stands still: on a
        # "down" surface the switch opens before the pallet has turned, and the lift's lag
        # carries the fork on down for a while after it is told to stop.
        if self.phase is Phase.ALIGNING and within:
            if m.aligned and abs(m.aligned[-1] - s.fork_height) > self.params.stall_min_motion:
                m.aligned.clear()
            m.aligned.append(s.fork_height)
        else:
            m.aligned.clear()
        return None

    def _fresh_estimate(self, t: float) -> TrackingEstimate | None:
        m = self.mem
        if m.estimate is None or t - m.estimate_t > self.params.camera_timeout:
            return None
        return m.estimate

    # --- phases -------------------------------------------------------------------------
    def _lowering(self, info: StepInfo, t: float, s: ForkState) -> ForkCommand:
        m, p = self.mem, self.params
        if s.limit_switch:
            m.release_height = None
            descent = m.start_height - s.fork_height
            if descent > p.max_descent or s.fork_height <= self._h_lo:
                return self._halt(
                    info,
                    f"lowered {descent * 1000:.0f} mm (fork at {s.fork_height:.3f} m) with the limit switch still on",
                )
            # stall: the lift is commanded down but the fork does not move (the chain cannot push)
            t_ref, h_ref = m.stall_ref
            if h_ref - s.fork_height > p.stall_min_motion:
                m.stall_ref = (t, s.fork_height)
            elif t - t_ref > p.stall_timeout:
                return self._halt(
                    info,
                    f"fork cannot descend (moved {1000 * max(h_ref - s.fork_height, 0.0):.1f} mm down in "
                    f"{t - t_ref:.1f} s) with the limit switch still on: the pallet is wedged on the fork",
                )
            halted = self._witness(info, t)
            if halted is not None:
                return halted
        else:
            m.witness_since = None
            if m.release_height is None:
                m.release_height = s.fork_height
                self._event(t, f"limit switch off at fork height {s.fork_height:.3f} m")
            if m.release_height - s.fork_height >= p.release_extra_descent:
                self._set_phase(info, Phase.ALIGNING, t)
                return self._aligning(info, t, s)
        lift = -p.lower_speed
        if p.alternate_tilt_and_height and abs(m.tilt_reference - s.tilt) > p.tilt_settle:
            lift = 0.0
        return self._command(info, lift, 0.0)

    def _witness(self, info: StepInfo, t: float) -> ForkCommand | None:
        """Second witness of unloading: the tracker's height offset against the limit switch."""
        m, p = self.mem, self.params
        est = self._fresh_estimate(t)
        if not self.needs_tracking or est is None:
            return None
        if est.height_offset > p.witness_height:
            if m.witness_since is None:
                m.witness_since = t
            elif t - m.witness_since > p.witness_timeout:
                return self._halt(
                    info,
                    f"sensors disagree: the limit switch says loaded but the tracker says the pallet rests "
                    f"{1000 * est.height_offset:.0f} mm above the fork's carry position for "
                    f"{t - m.witness_since:.1f} s (check the limit switch)",
                )
        else:
            m.witness_since = None
        return None

    def _aligning(self, info: StepInfo, t: float, s: ForkState) -> ForkCommand:
        m, p = self.mem, self.params
        if m.align_since is None:
            m.align_since = t
        est = self._fresh_estimate(t)
        if (
            self.needs_tracking
            and not s.limit_switch
            and est is not None
            and t - m.align_since > p.witness_timeout
            and est.height_offset < p.witness_release
        ):
            return self._halt(
                info,
                f"sensors disagree: the limit switch says released but the tracker says the pallet is still "
                f"carried (height offset {1000 * est.height_offset:.1f} mm after {t - m.align_since:.1f} s): "
                "check the limit switch",
            )
        if s.limit_switch:
            # the load bears on the heel again (e.g. the tilt moved the heel up): lower further
            m.align_since = None
            self._set_phase(info, Phase.LOWERING, t)
            m.stall_ref = (t, s.fork_height)
            return self._command(info, -p.lower_speed, 0.0)
        if self.adjusts_tilt:
            aligned = len(m.aligned) >= p.aligned_frames and self._fresh_estimate(t) is not None
            if not aligned or abs(m.tilt_reference - s.tilt) > p.tilt_settle:
                return self._command(info, 0.0, 0.0)
        self._start_withdrawal(info, t, s)
        return self._withdrawing(info, t, s)

    def _start_withdrawal(self, info: StepInfo, t: float, s: ForkState) -> None:
        self.mem.line = (s.odometry, s.fork_height, s.tilt)
        self.mem.tilt_reference = s.tilt
        self._set_phase(info, Phase.WITHDRAWING, t)

    def _withdrawing(self, info: StepInfo, t: float, s: ForkState) -> ForkCommand:
        p = self.params
        odo0, h0, tilt0 = self.mem.line
        withdrawn = odo0 - s.odometry  # reversing: odometry decreases
        # The line through the fork at tilt0: moving back by w raises the heel by w*tan(tilt0)
        # (positive tilt = tips down, so going back along the tines goes up).
        slope = math.tan(tilt0)
        target = h0 + max(withdrawn, 0.0) * slope
        err = target - s.fork_height
        info.withdrawn = withdrawn
        info.line_height_error = err
        if withdrawn >= self.insertion * math.cos(tilt0) + p.clear_margin:
            self._set_phase(info, Phase.DONE, t)
            return self._hold(info)
        lift = p.withdraw_kp * err + p.withdraw_speed * slope  # P + feed-forward along the line
        return self._command(info, lift, -p.withdraw_speed)

    # --- helpers ------------------------------------------------------------------------
    def _command(self, info: StepInfo, lift: float, drive: float) -> ForkCommand:
        info.phase = self.phase
        info.tilt_reference = self.mem.tilt_reference
        return ForkCommand(
            lift_velocity=float(lift),
            tilt_reference=float(self.mem.tilt_reference),
            drive_velocity=float(drive),
            phase=self.phase,
        )

    def _hold(self, info: StepInfo) -> ForkCommand:
        s = self.mem.last_state
        tilt = s.tilt if s is not None else (self.mem.tilt_reference or 0.0)
        info.phase = self.phase
        info.tilt_reference = tilt
        return ForkCommand.hold(tilt, self.phase, self.halt_reason)

    def _halt(self, info: StepInfo, reason: str) -> ForkCommand:
        self.halt_reason = reason
        self._set_phase(info, Phase.HALTED, info.t)
        self.mem.events[-1] = (info.t, f"halted: {reason}")
        return self._hold(info)

    def _set_phase(self, info: StepInfo, phase: Phase, t: float) -> None:
        self.phase = phase
        info.phase = phase
        info.event = phase.value
        self._event(t, phase.value)

    def _event(self, t: float, text: str) -> None:
        self.mem.events.append((t, text))


class NoTiltControl(UnloadController):
    """Baseline: fork tilt fixed; lower until the switch turns off, then withdraw straight
    along the fixed tilt line. Runs the tracker (when given) only to log its estimate."""

    adjusts_tilt = False
    needs_tracking = False
    name = "none"


def make_controller(cfg, kind: str = "proposed", tracker: TrackerLike | None = None, kinematics=None) -> UnloadController:
    """Build a controller from the config tree. ``kind``: ``"proposed"`` or ``"none"``.

    Without ``tracker`` one is made with :func:`palletrack.tracking.make_tracker`.
    """
    from ..kinematics import make_kinematics

    kin = kinematics or make_kinematics(cfg)
    if tracker is None:
        from ..tracking import make_tracker

        tracker = make_tracker(cfg)
    params = ControllerParams.from_config(cfg.controller)
    if kind == "proposed":
        return UnloadController(params, kin, tracker)
    if kind == "none":
        return NoTiltControl(params, kin, tracker)
    raise ValueError(f"unknown controller {kind!r}: expected 'proposed' or 'none'")
