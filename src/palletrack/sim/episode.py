"""Episodes: a controller drives the environment until it ends; the one log of what happened.

:func:`run_episode` owns the loop (reset, ``controller.step`` once per control period,
``env.step``), its termination (DONE, HALTED or the time limit) and the tail in which the
truck holds still so that what the pallet does once the tines are out is measured too.
:class:`EpisodeLog` is the record of it: the truth, what the sensors reported, what the
controller commanded, and the summary figures the outcome is decided from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..control import ForkCommand, Phase
from ..kinematics import ForkState
from ..tracking import Frame
from .env import Observation, UnloadEnv
from .truth import TRUTH_SERIES, GroundTruth

__all__ = ["Controller", "Recorder", "NullRecorder", "EpisodeLog", "run_episode"]


@runtime_checkable
class Controller(Protocol):
    """Anything that turns sensing into a command, called once per controller period.

    ``state`` is None when no new truck state arrived (only if ``sim.truck_state_hz`` <
    ``sim.control_hz``, or during a state dropout); ``frame`` is None when no camera frame
    arrived this period.
    """

    def step(self, t: float, state: ForkState | None, frame: Frame | None) -> ForkCommand: ...


class Recorder(Protocol):
    """Hook called by :func:`run_episode` (e.g. to keep a controller's estimates)."""

    def on_reset(self, env: UnloadEnv, obs: Observation) -> None: ...

    def on_step(self, obs: Observation, command: ForkCommand) -> None: ...

    def on_end(self, log: "EpisodeLog") -> None: ...


class NullRecorder:
    """The do-nothing recorder."""

    def on_reset(self, env, obs) -> None:
        pass

    def on_step(self, obs, command) -> None:
        pass

    def on_end(self, log) -> None:
        pass


@dataclass
class EpisodeLog:
    """Time series of one episode (one row per controller period) and its summary.

    Series (NumPy arrays of equal length, SI units, radians):

    - ``t``; ``truth[name]`` for every scalar field of :class:`GroundTruth` listed in
      ``EpisodeLog.TRUTH_SERIES`` (``truth["pallet_displacement"]`` is the distance the
      pallet moved on the surface since touchdown); ``pallet_displacement_xy`` (N, 2), the
      same as a vector in the surface's frame; ``truth_limit_switch``, ``truth_touched_down``;
    - the truck state as it arrived: ``state_fork_height``, ``state_tilt``, ``state_reach``,
      ``state_odometry``, ``state_stamp``, ``state_truck_stamp`` (NaN where none arrived),
      ``state_limit_switch`` (bool; False where none arrived) and ``state_valid``;
    - ``camera_frame`` (bool: a frame arrived this step) and ``camera_stamp`` (its capture
      time; NaN if none arrived);
    - the command issued: ``cmd_lift_velocity``, ``cmd_tilt_reference``,
      ``cmd_drive_velocity``, ``cmd_phase`` (list of :class:`Phase` values as strings).
      Rows after the controller ended (the tail) hold still with the final phase.

    Summary: ``end_reason`` ("done" | "halted" | "timeout": what ended the controller's
    part), ``final_phase``, ``halt_reason``, ``duration_s``, ``touchdown_time_s``,
    ``withdraw_start_s`` / ``done_time_s`` (None if never), ``drag_m`` (see
    :meth:`displacement_since`; None if there was no withdrawal), ``truck_travel_m``
    (largest true chassis travel from where the withdrawal started; 0 without one),
    ``max_displacement_m`` (since touchdown), ``final_displacement_m``,
    ``max_penetration_m``, ``final_truth`` (the last :class:`GroundTruth`, after the tail),
    ``camera_backend`` / ``camera_fallback_reason`` (None without a camera).
    """

    TRUTH_SERIES = TRUTH_SERIES

    scenario: str | None
    seed: int
    t: np.ndarray
    truth: dict[str, np.ndarray]
    pallet_displacement_xy: np.ndarray
    truth_limit_switch: np.ndarray
    truth_touched_down: np.ndarray
    state_fork_height: np.ndarray
    state_tilt: np.ndarray
    state_reach: np.ndarray
    state_odometry: np.ndarray
    state_stamp: np.ndarray
    state_truck_stamp: np.ndarray
    state_limit_switch: np.ndarray
    state_valid: np.ndarray
    camera_frame: np.ndarray
    camera_stamp: np.ndarray
    cmd_lift_velocity: np.ndarray
    cmd_tilt_reference: np.ndarray
    cmd_drive_velocity: np.ndarray
    cmd_phase: list[str]
    end_reason: str
    final_phase: str
    halt_reason: str | None
    duration_s: float
    touchdown_time_s: float | None
    final_truth: GroundTruth
    camera_backend: str | None = None
    camera_fallback_reason: str | None = None
    withdraw_start_s: float | None = field(init=False)
    done_time_s: float | None = field(init=False)
    drag_m: float | None = field(init=False)
    truck_travel_m: float = field(init=False)

    def __post_init__(self) -> None:
        self.withdraw_start_s = w = self.phase_start(Phase.WITHDRAWING.value)
        self.done_time_s = self.phase_start(Phase.DONE.value)
        self.drag_m = None if w is None else self.displacement_since(w)
        self.truck_travel_m = 0.0
        if w is not None:
            x = self.truth["chassis_x"][self.t >= w]
            self.truck_travel_m = float(np.max(np.abs(x - x[0])))

    @property
    def max_displacement_m(self) -> float:
        return float(self.truth["pallet_displacement"].max())

    @property
    def final_displacement_m(self) -> float:
        return float(self.truth["pallet_displacement"][-1])

    @property
    def max_penetration_m(self) -> float:
        return float(self.truth["max_penetration"].max())

    def displacement_since(self, t0: float) -> float:
        """Largest in-plane distance (m) the pallet moved on the surface after ``t0``,
        measured from where it was at ``t0``: the drag metric (from ``t0`` = the start of
        the withdrawal, settling while lowering is not drag)."""
        i0 = int(np.searchsorted(self.t, t0 - 1e-9))
        if i0 >= len(self.t):
            return 0.0
        xy = self.pallet_displacement_xy[i0:]
        return float(np.max(np.hypot(*(xy - xy[0]).T)))

    def phase_start(self, phase: str) -> float | None:
        """Time of the first row commanded in ``phase`` (a :class:`Phase` value)."""
        return next((float(t) for t, p in zip(self.t, self.cmd_phase) if p == phase), None)

    def summary(self) -> dict[str, Any]:
        """The summary as a JSON-friendly dict (SI units; angles also in degrees)."""
        f = self.final_truth
        return {
            "scenario": self.scenario,
            "seed": self.seed,
            "end_reason": self.end_reason,
            "final_phase": self.final_phase,
            "halt_reason": self.halt_reason,
            "duration_s": self.duration_s,
            "touchdown_time_s": self.touchdown_time_s,
            "withdraw_start_s": self.withdraw_start_s,
            "done_time_s": self.done_time_s,
            "drag_m": self.drag_m,
            "truck_travel_m": self.truck_travel_m,
            "max_displacement_m": self.max_displacement_m,
            "final_displacement_m": self.final_displacement_m,
            "max_penetration_m": self.max_penetration_m,
            "final_fork_tilt_deg": math.degrees(f.tilt),
            "final_true_relative_tilt_deg": math.degrees(f.relative_tilt),
            "final_pallet_pitch_deg": math.degrees(f.pallet_pitch),
            "final_surface_pitch_deg": math.degrees(f.surface_pitch),
            "final_tip_clearance_m": f.tip_clearance,
            "camera_backend": self.camera_backend,
            "camera_fallback_reason": self.camera_fallback_reason,
        }


class _Rows:
    """What the log keeps of each step: scalars only (a frame's cloud is 4.4 MB)."""

    def __init__(self):
        self.t: list[float] = []
        self.truth: list[GroundTruth] = []
        self.state: list[ForkState | None] = []
        self.frame_stamp: list[float] = []
        self.cmd: list[ForkCommand] = []

    def add(self, obs: Observation, cmd: ForkCommand) -> None:
        self.t.append(obs.t)
        self.truth.append(obs.truth)
        self.state.append(obs.state)
        self.frame_stamp.append(obs.frame.stamp if obs.frame is not None else math.nan)
        self.cmd.append(cmd)

    def state_series(self, attr: str) -> np.ndarray:
        return np.array([getattr(s, attr) if s is not None and getattr(s, attr) is not None else math.nan
                         for s in self.state], dtype=np.float64)


def run_episode(
    env: UnloadEnv,
    controller: Controller,
    max_time_s: float | None = None,
    *,
    recorder: Recorder | None = None,
    tail_s: float = 0.5,
) -> EpisodeLog:
    """Reset ``env`` and run ``controller`` until it reports DONE or HALTED, or ``max_time_s``
    (default: the scenario's ``max_duration_s``, else 120 s) has passed.

    After DONE/HALTED the truck holds still for ``tail_s`` more (logged, with the final
    phase) so that whatever the pallet does once the tines are out is measured too.
    Raises :class:`~palletrack.sim.physics.SimulationDiverged` if the physics blows up.
    """
    recorder = recorder or NullRecorder()
    if max_time_s is None:
        max_time_s = env.scenario.max_duration_s if env.scenario is not None else 120.0
    obs = env.reset()
    recorder.on_reset(env, obs)
    rows = _Rows()
    end_reason = "timeout"
    while True:
        cmd = controller.step(obs.t, obs.state, obs.frame)
        if not isinstance(cmd, ForkCommand):
            raise TypeError(f"controller returned {type(cmd).__name__}, not ForkCommand")
        rows.add(obs, cmd)
        recorder.on_step(obs, cmd)
        if cmd.phase in (Phase.DONE, Phase.HALTED):
            end_reason = "done" if cmd.phase is Phase.DONE else "halted"
            break
        if obs.t + 1e-9 >= max_time_s:
            break
        obs = env.step(cmd)
    final_cmd = cmd
    if end_reason != "timeout":
        hold = ForkCommand.hold(final_cmd.tilt_reference, final_cmd.phase, final_cmd.halt_reason)
        t_end = obs.t + tail_s
        while obs.t + 1e-9 < t_end:
            obs = env.step(hold)
            rows.add(obs, hold)
            recorder.on_step(obs, hold)
    log = _make_log(env, rows, end_reason, final_cmd)
    recorder.on_end(log)
    return log


def _make_log(env: UnloadEnv, rows: _Rows, end_reason: str, final_cmd: ForkCommand) -> EpisodeLog:
    t = np.array(rows.t)
    phases = [c.phase.value for c in rows.cmd]
    last = rows.truth[-1]
    return EpisodeLog(
        scenario=env.scenario.name if env.scenario is not None else None,
        seed=env.seed,
        t=t,
        truth={k: np.array([getattr(g, k) for g in rows.truth], dtype=np.float64) for k in TRUTH_SERIES},
        pallet_displacement_xy=np.array([g.pallet_displacement_xy for g in rows.truth]).reshape(len(t), 2),
        truth_limit_switch=np.array([g.limit_switch for g in rows.truth], dtype=bool),
        truth_touched_down=np.array([g.touched_down for g in rows.truth], dtype=bool),
        state_fork_height=rows.state_series("fork_height"),
        state_tilt=rows.state_series("tilt"),
        state_reach=rows.state_series("reach"),
        state_odometry=rows.state_series("odometry"),
        state_stamp=rows.state_series("stamp"),
        state_truck_stamp=rows.state_series("truck_stamp"),
        state_limit_switch=np.array([bool(s.limit_switch) if s is not None else False for s in rows.state]),
        state_valid=np.array([s is not None for s in rows.state], dtype=bool),
        camera_frame=np.isfinite(np.array(rows.frame_stamp)),
        camera_stamp=np.array(rows.frame_stamp),
        cmd_lift_velocity=np.array([c.lift_velocity for c in rows.cmd]),
        cmd_tilt_reference=np.array([c.tilt_reference for c in rows.cmd]),
        cmd_drive_velocity=np.array([c.drive_velocity for c in rows.cmd]),
        cmd_phase=phases,
        end_reason=end_reason,
        final_phase=final_cmd.phase.value,
        halt_reason=final_cmd.halt_reason,
        duration_s=float(t[-1]),
        touchdown_time_s=last.touchdown_time,
        final_truth=last,
        camera_backend=env.camera_backend,
        camera_fallback_reason=env.camera_fallback_reason,
    )
