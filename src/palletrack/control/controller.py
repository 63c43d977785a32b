"""The unloading controller of the paper, guarded in every phase (pure core).

One object drives the simulator and a real truck alike: each step it gets the time on its
own monotonic clock, the newest truck state (:class:`ForkState`, or None) and the newest
camera frame (:class:`~palletrack.tracking.Frame`, or None), and returns a
:class:`ForkCommand`. It never waits for ICP: frames go to a
:class:`~palletrack.control.tracking_runner.TrackingRunner` with the fork state at the
frame's stamp (:class:`~palletrack.control.history.StateHistory`), and finished estimates
are used on later steps, each with its age known. This module is the state machine; the
input intake is :mod:`.intake`, what a tracking result does is :mod:`.results`, the
withdrawal's guards are :mod:`.withdrawal`.

Phases::

    IDLE -> LOWERING -> (switch off) -> ALIGNING -> WITHDRAWING -> DONE
                 \\______________________________________________/
                               any of them -> HALTED(reason)

- LOWERING: lower at constant speed; on every new estimate, when ``|relative_tilt| >
  threshold`` set ``tilt_reference = tilt at the frame + relative_tilt`` (the paper's rule
  for imprecise hydraulics). Optionally hold the lift while the tilt moves.
- When the (debounced) limit switch turns off, keep lowering ``release_extra_descent`` for
  clearance, then withdraw only once ``aligned_frames`` consecutive estimates, from frames
  taken after that with the fork standing still, say ``|relative_tilt|`` is below the
  threshold (ALIGNING; bounded by ``align_timeout``).
- WITHDRAWING: along the fork's line, bounded and watched (:mod:`.withdrawal`).
- HALTED: zero lift and drive, tilt held, a reason. Never leaves HALTED.

The baseline :class:`NoTiltControl` (the paper's Cases 2 and 4) never moves the tilt and
needs no tracking (it logs estimates when it has a tracker).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..kinematics import ForkState, TruckKinematics
from ..tracking.frame import Frame
from . import fast
from .command import ForkCommand, Phase
from .history import StateHistory
from .inputs import InputGate, SwitchDebouncer
from .intake import InputIntake
from .memory import Memory, StepInfo
from .params import ControllerParams
from .results import ResultHandling
from .tracking_runner import ScheduledRunner, TrackerLike, TrackingRunner
from .withdrawal import WithdrawalMonitor

__all__ = ["StepInfo", "UnloadController", "NoTiltControl", "make_controller"]

class UnloadController(InputIntake, ResultHandling):
    """The paper's unloading controller. ``step(now, state, frame) -> ForkCommand``.

    ``runner``: where tracking runs; default a :class:`ScheduledRunner` with the measured
    compute time as latency (a truck uses a ``ThreadedRunner``). ``sensors``: the names of
    the sensors whose frames the start waits for (:func:`make_controller`: the config's
    ``sensors:``; empty: any frame).
    """

    adjusts_tilt = True
    needs_tracking = True
    name = "proposed"

    def __init__(
        self,
        params: ControllerParams,
        kinematics: TruckKinematics,
        tracker: TrackerLike | None,
        runner: TrackingRunner | None = None,
        sensors: Sequence[str] = (),
    ):
        if self.needs_tracking and tracker is None and runner is None:
            raise ValueError(f"{type(self).__name__} needs a tracker")
        self.params = params
        self.kin = kinematics
        self.tracker = tracker
        self.sensors = tuple(sensors)
        self._make_runner = (lambda: runner) if runner is not None else (
            (lambda: ScheduledRunner(tracker)) if tracker is not None else (lambda: None)
        )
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
        self.mem = Memory()
        self.gate = InputGate(self.params.max_frame_age)
        self.history = StateHistory(self.params.state_history, smoothing_s=self.params.state_smoothing)
        self.switch = SwitchDebouncer(self.params.switch_debounce)
        self.runner = self._make_runner()
        self.last_info: StepInfo | None = None

    @property
    def events(self) -> list[tuple[float, str]]:
        """(t, text) of every phase change, halt and first rejection of each kind."""
        return self.mem.events

    @property
    def rejections(self) -> dict[str, int]:
        """How many inputs were rejected, by kind of reason."""
        return dict(self.mem.rejections)

    def step(self, now: float, state: ForkState | None, frame: Frame | None) -> ForkCommand:
        m, p = self.mem, self.params
        info = StepInfo(t=now, phase=self.phase)
        self.last_info = info
        if self.phase in (Phase.HALTED, Phase.DONE):
            return self._hold(info)
        if not math.isfinite(now):
            return self._halt(info, f"controller clock not finite ({now})")
        if m.now is not None and now < m.now:
            return self._halt(info, f"controller clock went backwards ({now:.6f} s after {m.now:.6f} s)")
        m.now = now
        if m.t0 is None:
            m.t0 = now

        if state is not None:
            halted = self._take_state(info, now, state)
            if halted is not None:
                return halted
        if m.last_state is None:
            if now - m.t0 > p.stale_timeout:
                return self._halt(info, f"no truck state received for {now - m.t0:.2f} s{self._last_rejected()}")
            return self._hold(info)
        if now - m.last_state.stamp > p.stale_timeout:
            return self._halt(info, f"truck state stale: last one {now - m.last_state.stamp:.2f} s old{self._last_rejected()}")
        if now - m.t0 > p.timeout:
            return self._halt(info, f"overall timeout after {now - m.t0:.1f} s in phase {self.phase.value}")
        s = m.last_state

        if self.phase is Phase.IDLE:
            if not self._ready_to_start(now, frame):
                return self._hold(info)  # the fork stands still: the start frame's state settles
            m.lowering_from = now
            m.start_height = s.fork_height
            m.tilt_reference = s.tilt
            m.stall_ref = (now, s.fork_height)
            m.last_frame_rx = now  # the camera watchdog starts with the descent
            self._set_phase(info, Phase.LOWERING, now)

        if frame is not None:
            halted = self._take_frame(info, now, frame)
            if halted is not None:
                return halted
        if self.runner is not None:
            for result in self.runner.poll(now):
                halted = self._on_result(info, now, result)
                if halted is not None:
                    return halted
        if self._tracking_needed() and now - m.last_frame_rx > p.camera_timeout:
            return self._halt(info, f"no usable camera frame for {now - m.last_frame_rx:.2f} s{self._last_rejected()}")

        waiting, halted = self._waiting(info, now)
        if halted is not None:
            return halted
        if waiting:  # the load check must judge and cannot: stand still (the tilt holds its reference)
            m.stall_ref = (now, s.fork_height)
            return self._command(info, 0.0, 0.0)
        if self.phase is Phase.LOWERING:
            return self._lowering(info, now, s)
        if self.phase is Phase.ALIGNING:
            return self._aligning(info, now, s)
        if self.phase is Phase.WITHDRAWING:
            return self._withdrawing(info, now, s)
        raise AssertionError(f"unhandled phase {self.phase}")

    def _ready_to_start(self, now: float, frame: Frame | None) -> bool:
        """Whether the descent may begin: ``start_settle`` s of truck states kept (the fork
        standing still) and, when tracking, a camera frame in this step to start on, with
        every sensor of a several-sensor tracker in it (the start builds each one's
        reference and the load check from them: a guard camera out at that moment left the
        check unbuildable, sweep-tall run 108). At most ``camera_timeout`` longer: then the
        start takes what there is and the watchdogs speak."""
        p = self.params
        if p.start_settle <= 0:
            return True
        if self.history.span < p.start_settle:
            return False
        if self.runner is None or now - self.mem.t0 > p.start_settle + p.camera_timeout:
            return True
        if frame is None:
            return False
        return set(self.sensors) <= {frame.sensor, *(o.sensor for o in frame.others)}

    def halt(self, now: float, reason: str) -> ForkCommand:
        """Stop for a reason found outside the controller (a truck fault bit, Ctrl-C): zero
        lift and drive, tilt held, and HALTED for good. Returns the stop command."""
        info = StepInfo(t=now, phase=self.phase)
        self.last_info = info
        if self.phase in (Phase.HALTED, Phase.DONE):
            return self._hold(info)
        return self._halt(info, reason)

    def close(self) -> None:
        if self.runner is not None:
            self.runner.close()

    # --- phases -------------------------------------------------------------------------
    def _lowering(self, info: StepInfo, now: float, s: ForkState) -> ForkCommand:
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
                m.stall_ref = (now, s.fork_height)
            elif now - t_ref > p.stall_timeout:
                return self._halt(
                    info,
                    f"fork cannot descend (moved {1000 * max(h_ref - s.fork_height, 0.0):.1f} mm down in "
                    f"{now - t_ref:.1f} s) with the limit switch still on: the pallet is wedged on the fork",
                )
            halted = self._witness(info, now)
            if halted is not None:
                return halted
        else:
            m.witness_since = None
            m.touched = True
            if m.release_height is None:
                m.release_height = s.fork_height
                self._event(now, f"limit switch off at fork height {s.fork_height:.3f} m")
            if m.release_height - s.fork_height >= p.release_extra_descent:
                self._set_phase(info, Phase.ALIGNING, now)
                return self._aligning(info, now, s)
        lift = -p.lower_speed
        if p.mode == "fast" and self.needs_tracking:  # the baseline keeps the paper's descent
            lift = -fast.descent_speed(p, m, now, s, (self._tilt_lo, self._tilt_hi) if self.adjusts_tilt else None)
        if p.alternate_tilt_and_height and abs(m.tilt_reference - s.tilt) > p.tilt_settle:
            lift = 0.0
        return self._command(info, lift, 0.0)

    def _witness(self, info: StepInfo, now: float) -> ForkCommand | None:
        """Second witness of unloading: the tracker's height offset against the limit switch."""
        m, p = self.mem, self.params
        est = self._fresh_estimate(now)
        if not self.needs_tracking or est is None:
            return None
        if est.height_offset > p.witness_height:
            if m.witness_since is None:
                m.witness_since = now
            elif now - m.witness_since > p.witness_timeout:
                return self._halt(
                    info,
                    f"sensors disagree: the limit switch says loaded but the tracker says the pallet rests "
                    f"{1000 * est.height_offset:.0f} mm above the fork's carry position for "
                    f"{now - m.witness_since:.1f} s (check the limit switch)",
                )
        else:
            m.witness_since = None
        return None

    def _aligning(self, info: StepInfo, now: float, s: ForkState) -> ForkCommand:
        m, p = self.mem, self.params
        if m.align_since is None:
            m.align_since = now
            m.aligned.clear()
            m.aligned_poses.clear()
        est = self._fresh_estimate(now)
        if (
            self.needs_tracking
            and not s.limit_switch
            and est is not None
            and now - m.align_since > p.witness_timeout
            and est.height_offset < p.witness_release
        ):
            return self._halt(
                info,
                f"sensors disagree: the limit switch says released but the tracker says the pallet is still "
                f"carried (height offset {1000 * est.height_offset:.1f} mm after {now - m.align_since:.1f} s): "
                "check the limit switch",
            )
        if s.limit_switch:
            # the load bears on the heel again (e.g. the tilt moved the heel up): lower further
            m.align_since = None
            self._set_phase(info, Phase.LOWERING, now)
            m.stall_ref = (now, s.fork_height)
            return self._command(info, -p.lower_speed, 0.0)
        if now - m.align_since > p.align_timeout:
            rel = f"{math.degrees(est.relative_tilt):.2f} deg" if est is not None else "unknown"
            return self._halt(info, f"could not align within {p.align_timeout:.1f} s (relative tilt {rel})")
        if self.adjusts_tilt:
            aligned = len(m.aligned) >= p.aligned_frames and est is not None
            if not aligned or abs(m.tilt_reference - s.tilt) > p.tilt_settle:
                return self._command(info, 0.0, 0.0)
        if self.needs_tracking and (est is None or est.height_offset < p.witness_release):
            # the switch says released; the tracker must agree that the pallet rests before
            # the fork backs out (else the witness above halts after witness_timeout_s)
            return self._command(info, 0.0, 0.0)
        if p.mode == "fast" and self.needs_tracking and not fast.settled(p, m, m.align_since):
            return self._command(info, 0.0, 0.0)  # the surface still moves (a sprung bed sinking on)
        self._start_withdrawal(info, now, s)
        return self._withdrawing(info, now, s)

    def _start_withdrawal(self, info: StepInfo, now: float, s: ForkState) -> None:
        m = self.mem
        anchor = None
        if self.needs_tracking and m.aligned_poses:
            # the resting pallet as the aligned estimates saw it (the fork standing still):
            # their mean position halves the anchor's noise for the drag check (each with
            # its reach reading's noise taken out, results.py)
            T = np.array(m.aligned_poses[-1][0], dtype=float)
            pos = np.array([P[:3, 3] + np.array([-(o - m.aligned_poses[-1][1]), 0.0, 0.0]) for P, o in m.aligned_poses])
            T[:3, 3] = pos.mean(axis=0)
            anchor = (T, m.aligned_poses[-1][1])
        elif self.needs_tracking and m.estimate is not None and m.estimate_state is not None:
            anchor = (np.asarray(m.estimate.T_o_pallet, dtype=float), m.estimate_state.odometry)
        m.withdrawal = WithdrawalMonitor(self.params, self.insertion, now, s, anchor)
        m.tilt_reference = s.tilt
        m.invalid_frames = 0
        self._set_phase(info, Phase.WITHDRAWING, now)

    def _withdrawing(self, info: StepInfo, now: float, s: ForkState) -> ForkCommand:
        p, wd = self.params, self.mem.withdrawal
        withdrawn = wd.withdrawn(s)
        err = wd.target_height(withdrawn) - s.fork_height
        info.withdrawn = withdrawn
        info.line_height_error = err
        if withdrawn >= wd.done_distance:
            self._set_phase(info, Phase.DONE, now)
            return self._hold(info)
        speed = p.withdraw_speed
        if p.mode == "fast" and self.needs_tracking and wd.anchor is not None:
            speed = fast.withdraw_speed(p, self.mem, now, withdrawn)
        reason = wd.check_state(now, s, speed)
        if reason is not None:
            return self._halt(info, f"withdrawal: {reason}")
        # P + feed-forward along the line: moving back by w raises the heel by w*tan(tilt0)
        lift = p.withdraw_kp * err + speed * math.tan(wd.tilt0)
        return self._command(info, lift, -speed)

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


def make_controller(
    cfg,
    kind: str = "proposed",
    tracker: TrackerLike | None = None,
    kinematics=None,
    runner: TrackingRunner | None = None,
) -> UnloadController:
    """Build a controller from the config tree. ``kind``: ``"proposed"`` or ``"none"``.

    Without ``tracker`` one is made with :func:`palletrack.tracking.make_tracker`; without
    ``runner`` it runs in a :class:`ScheduledRunner` (measured compute time as latency).
    """
    from ..kinematics import make_kinematics

    kin = kinematics or make_kinematics(cfg)
    if tracker is None and runner is None:
        from ..tracking import make_tracker

        tracker = make_tracker(cfg)
    params = ControllerParams.from_config(cfg.controller)
    sensors = tuple(s.name for s in cfg.sensors)
    if kind == "proposed":
        return UnloadController(params, kin, tracker, runner, sensors)
    if kind == "none":
        return NoTiltControl(params, kin, tracker, runner, sensors)
    raise ValueError(f"unknown controller {kind!r}: expected 'proposed' or 'none'")
