"""The unloading environment: owns time, sensors and ground truth; runs episodes.

Time
----
The physics runs at ``sim.physics_hz``. :meth:`UnloadEnv.step` advances one controller
period (``1 / sim.control_hz``, 20 ms by default). Within it, the truck state is sampled
every ``1 / sim.truck_state_hz`` and the camera every ``1 / camera.rate_hz``, each on a
physics step; an :class:`Observation` carries what was sampled since the previous step
(``state`` / ``cloud`` are ``None`` when nothing new arrived). Every period must be a
whole number of physics steps (checked when the env is built; :class:`ConfigError`).

Commands (:class:`~palletrack.control.ForkCommand`)
----------------------------------------------------
- ``lift_velocity`` is integrated into the lift servo's position reference (clipped to
  ``sim.lift.max_speed_m_s`` and the fork-height range; below ``sim.lift.deadband_m_s``
  it does nothing). The servo reaches it through a first-order lag and can only pull: a
  fork resting on something stays there while the reference runs on below it (a slack
  chain), and must be taken up again before the fork rises.
- ``tilt_reference`` goes to the tilt servo through a rate limit (``sim.tilt.max_rate_deg_s``),
  a deadband (changes below ``sim.tilt.deadband_deg`` are ignored) and a lag.
- ``drive_velocity`` is the chassis velocity servo's set point; the reach stays put.

Ground truth (:class:`GroundTruth`) comes with every observation: true poses, the pallet's
displacement on the surface since it touched down (the drag metric), contact forces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Protocol, runtime_checkable

import numpy as np

from ..config import Config, ConfigError, steps_per_period
from ..control import ForkCommand, Phase
from ..kinematics import ForkState, make_camera, se3
from .camera import DepthCamera
from .model import build_scene
from .physics import Physics
from .scenarios import Scenario, get_scenario, scenario_config

__all__ = [
    "GroundTruth",
    "Observation",
    "UnloadEnv",
    "Controller",
    "Recorder",
    "NullRecorder",
    "EpisodeLog",
    "run_episode",
    "make_env",
]


@dataclass(frozen=True, kw_only=True)
class GroundTruth:
    """What really happened at time ``t`` (SI units, radians; poses in o).

    - ``T_o_pallet``: the pallet frame (top-surface centre); ``pallet_pitch``/``pallet_roll``
      its pitch and roll in o (:func:`se3.pitch` convention: positive = far end down);
    - ``T_o_fork``, ``fork_pitch``, ``fork_roll``: the fork frame (heel, tines' top); ``tilt``,
      ``fork_height``, ``reach``: the true joint values; ``chassis_x``: travel since the start;
    - ``relative_tilt`` = pallet pitch - fork pitch; ``relative_roll`` likewise;
    - ``height_offset``: how far the pallet's top sits above where the fork would carry it
      (z in o; ~0 while carried, grows once the pallet rests and the fork goes on down);
    - ``touched_down``/``touchdown_time``: whether (since when) the pallet has touched the target
      surface (first pallet-surface force above ``sim.touchdown_force_n``); ``pallet_displacement``: in-plane travel (m) of the pallet's bottom centre on the
      surface since touchdown (0 before) -- the drag metric; ``pallet_displacement_xy``: the
      same as a vector in the surface frame (x along the surface away from the truck);
    - ``tip_clearance``: how far the fork tips are behind the pallet's near face, along the
      pallet (m, negative while the tines are inside);
    - ``limit_switch``/``switch_force``: the heel switch's truth and its touch reading (N);
    - ``heel_force``/``tip_force``: tine-pallet normal force near the heel / the tips (N),
      ``tine_pallet_force`` over the whole tines, ``pallet_surface_force`` pallet on surface;
    - ``lift_force``: force in the lift chain (N; 0 = slack);
    - ``surface_pitch``: the target surface's pitch in o now (a bed moves);
    - ``max_penetration``: deepest contact in the scene not involving a cabbage (m);
      ``load_penetration``: deepest contact involving a cabbage (m; 0 without).
    """

    t: float
    T_o_pallet: np.ndarray
    pallet_pitch: float
    pallet_roll: float
    T_o_fork: np.ndarray
    fork_pitch: float
    fork_roll: float
    tilt: float
    fork_height: float
    reach: float
    chassis_x: float
    relative_tilt: float
    relative_roll: float
    height_offset: float
    touched_down: bool
    touchdown_time: float | None
    pallet_displacement: float
    pallet_displacement_xy: np.ndarray
    tip_clearance: float
    limit_switch: bool
    switch_force: float
    heel_force: float
    tip_force: float
    tine_pallet_force: float
    pallet_surface_force: float
    lift_force: float
    surface_pitch: float
    max_penetration: float
    load_penetration: float


@dataclass(frozen=True)
class Observation:
    """One controller step's worth of sensing.

    ``state``: the truck state sampled during this step (None if none was due);
    ``cloud``: the camera frame captured during this step, (H, W, 3) float32 in the
    optical frame C, NaN where invalid (None if none was due); ``cloud_stamp``: its
    capture time; ``truth``: ground truth at ``t`` (for logs and tests, never for a
    controller).
    """

    t: float
    state: ForkState | None
    cloud: np.ndarray | None
    cloud_stamp: float | None
    truth: GroundTruth


@runtime_checkable
class Controller(Protocol):
    """Anything that turns sensing into a command, called once per controller period.

    ``state`` is None when no new truck state arrived (only if ``sim.truck_state_hz`` <
    ``sim.control_hz``); ``cloud`` is None when no camera frame arrived this period.
    """

    def step(self, t: float, state: ForkState | None, cloud: np.ndarray | None) -> ForkCommand: ...


class Recorder(Protocol):
    """Hook called by :func:`run_episode` (e.g. to keep a controller's estimates or frames)."""

    def on_reset(self, env: "UnloadEnv", obs: Observation) -> None: ...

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


class UnloadEnv:
    """The simulated unloading scene around one truck, one pallet and one surface.

    Parameters
    ----------
    cfg : the *base* config (defaults + file); ``scenario``'s overrides and then
        ``overrides`` (e.g. the command line's ``--set``) are applied on top, validated
        like the file. ``env.cfg`` is the effective config (write it next to results).
    scenario : a registered :class:`Scenario` or its name; None runs ``cfg`` as it is.
    overrides : ``["key.path=value", ...]`` or a mapping, applied last.
    seed : RNG seed (cabbage layout, sensor noise); default: the scenario's seed (or 0).
    camera_backend : overrides ``sim.camera.backend``.
    camera : False leaves the camera out (``env.camera`` is None, ``obs.cloud`` always None).

    Usage::

        env = UnloadEnv(load_config(), "paper-sim-1")
        obs = env.reset()
        while ...:
            obs = env.step(controller.step(obs.t, obs.state, obs.cloud))
        env.close()
    """

    def __init__(
        self,
        cfg: Config,
        scenario: Scenario | str | None = None,
        *,
        overrides: Iterable[str] | Mapping[str, Any] = (),
        seed: int | None = None,
        camera_backend: str | None = None,
        camera: bool = True,
    ):
        if isinstance(scenario, str):
            scenario = get_scenario(scenario)
        self.scenario = scenario
        if scenario is not None:
            cfg = scenario_config(cfg, scenario, overrides)
        elif overrides:
            cfg = scenario_config(cfg, None, overrides)
        self.cfg = cfg
        self.seed = int(seed if seed is not None else (scenario.seed if scenario is not None else 0))
        s = cfg.sim
        self.n_control = steps_per_period(s.physics_hz, s.control_hz, "sim.control_hz")
        self.n_state = steps_per_period(s.physics_hz, s.truck_state_hz, "sim.truck_state_hz")
        self.n_camera = steps_per_period(s.physics_hz, cfg.camera.rate_hz, "camera.rate_hz")
        seq = np.random.SeedSequence(self.seed)
        build_seed, self._noise_seed = seq.spawn(2)
        self.scene = build_scene(cfg, int(build_seed.generate_state(1)[0]))
        self.physics = Physics(self.scene)
        self.kin = self.scene.kin
        self.intrinsics = make_camera(cfg)
        cam = s.camera
        self.camera: DepthCamera | None = None
        if camera:
            self.camera = DepthCamera(
                self.physics.model,
                self.physics.data,
                self.intrinsics,
                backend=camera_backend or cam.backend,
                noise_sigma_m=cam.noise_sigma_m,
                noise_sigma_fraction=cam.noise_sigma_fraction,
                invalid_fraction=cam.invalid_fraction,
                raycast_threads=cam.raycast_threads,
            )
        self.camera_enabled = camera
        self.dt = 1.0 / s.physics_hz
        self.control_period = self.n_control * self.dt
        self._k = 0
        self._ready = False

    # --- life cycle ------------------------------------------------------------------
    def close(self) -> None:
        if self.camera is not None:
            self.camera.close()

    def __enter__(self) -> "UnloadEnv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def t(self) -> float:
        """Episode time (s); 0 at the end of :meth:`reset`."""
        return self._k * self.dt

    def reset(self, seed: int | None = None) -> Observation:
        """Start the episode: place everything, let it settle for ``sim.settle_s``, return the
        first observation (with a truck state and a camera frame) at t = 0.

        ``seed`` re-seeds the sensor noise only (the scene was built with the env's seed).
        After it, ``env.settled`` says whether everything came to rest within ``sim.settle_s``
        (``env.settle_time_s``, ``env.settle_residual_speed`` in m/s say how it went).
        """
        s = self.cfg.sim
        ph = self.physics
        ph.reset()
        lay = self.scene.layout
        self._lift_ref = lay.state0.fork_height
        self._tilt_ref = lay.state0.tilt
        self._reach_ref = lay.state0.reach
        self._drive = 0.0
        self._apply_controls()
        # settle: at least min_settle_s, then until every free body (pallet, cabbages) and the
        # bed have been slower than settle_speed_m_s for a while, at most settle_s
        quiet_needed = max(1, int(round(0.2 / self.control_period)))
        quiet = 0
        n_max = int(round(s.settle_s / self.control_period))
        n_min = int(round(min(s.min_settle_s, s.settle_s) / self.control_period))
        k = 0
        speed = 0.0
        while k < n_max:
            ph.step(self.n_control)
            k += 1
            speed = ph.max_body_speed()
            quiet = quiet + 1 if speed < s.settle_speed_m_s else 0
            if k >= n_min and quiet >= quiet_needed:
                break
        self.settle_time_s = k * self.control_period
        self.settled = quiet >= quiet_needed
        self.settle_residual_speed = speed
        ph.data.time = 0.0
        self._k = 0
        self._rng = np.random.default_rng(self._noise_seed if seed is None else seed)
        self._odometry = 0.0
        self._odo_last_x = ph.chassis_x()
        self._touchdown_time: float | None = None
        self._touchdown_p_S: np.ndarray | None = None
        self._ready = True
        state = self._sample_state()
        cloud = self._sample_cloud() if self.camera_enabled else None
        return Observation(t=0.0, state=state, cloud=cloud, cloud_stamp=0.0 if cloud is not None else None,
                           truth=self._truth())

    # --- stepping --------------------------------------------------------------------
    def _apply_controls(self) -> None:
        self.physics.set_controls(drive=self._drive, reach=self._reach_ref, lift=self._lift_ref, tilt=self._tilt_ref)

    def _take_command(self, cmd: ForkCommand) -> None:
        s = self.cfg.sim
        values = (cmd.lift_velocity, cmd.tilt_reference, cmd.drive_velocity)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"non-finite command {cmd}")
        v = float(np.clip(cmd.lift_velocity, -s.lift.max_speed_m_s, s.lift.max_speed_m_s))
        if abs(v) < s.lift.deadband_m_s:
            v = 0.0
        lo, hi = self.kin.geometry.fork_height_range
        self._lift_ref = float(np.clip(self._lift_ref + v * self.control_period, lo, hi))
        lo, hi = self.kin.geometry.tilt_range
        target = float(np.clip(cmd.tilt_reference, lo, hi))
        err = target - self._tilt_ref
        if abs(err) >= math.radians(s.tilt.deadband_deg):
            step = math.radians(s.tilt.max_rate_deg_s) * self.control_period
            self._tilt_ref += float(np.clip(err, -step, step))
        self._drive = float(np.clip(cmd.drive_velocity, -s.drive.max_speed_m_s, s.drive.max_speed_m_s))
        self._apply_controls()

    def step(self, command: ForkCommand) -> Observation:
        """Apply ``command`` and advance one controller period."""
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        self._take_command(command)
        ph = self.physics
        k_end = self._k + self.n_control
        state = cloud = stamp = None
        while self._k < k_end:
            nxt = min(k_end, _next_multiple(self._k, self.n_state))
            if self.camera_enabled:
                nxt = min(nxt, _next_multiple(self._k, self.n_camera))
            ph.step(nxt - self._k)
            self._k = nxt
            if self._k % self.n_state == 0:
                state = self._sample_state()
            if self._k % self.n_camera == 0 and self.camera_enabled:
                cloud, stamp = self._sample_cloud(), self.t
        return Observation(t=self.t, state=state, cloud=cloud, cloud_stamp=stamp, truth=self._truth())

    # --- sensors ---------------------------------------------------------------------
    def _sample_state(self) -> ForkState:
        s = self.cfg.sim.sensors
        ph, rng = self.physics, self._rng
        x = ph.chassis_x()
        dx = x - self._odo_last_x
        self._odo_last_x = x
        self._odometry += dx * (1.0 - s.odometry_slip_fraction) + s.odometry_noise_fraction * abs(dx) * rng.standard_normal()
        return ForkState(
            reach=ph.reach() + s.reach_noise_m * rng.standard_normal(),
            fork_height=ph.fork_height() + s.fork_height_noise_m * rng.standard_normal(),
            tilt=ph.tilt() + math.radians(s.tilt_noise_deg) * rng.standard_normal(),
            limit_switch=ph.switch_force() > self.cfg.sim.limit_switch.threshold_n,
            odometry=self._odometry,
            stamp=self.t,
        )

    def _sample_cloud(self) -> np.ndarray:
        return self.camera.cloud(self._rng)

    def true_state(self) -> ForkState:
        """The truck state without noise, now (odometry = true chassis travel)."""
        st = self.physics.true_state()
        return ForkState(reach=st.reach, fork_height=st.fork_height, tilt=st.tilt, limit_switch=st.limit_switch,
                         odometry=st.odometry, stamp=self.t)

    def _truth(self) -> GroundTruth:
        ph, kin, p = self.physics, self.kin, self.cfg.pallet
        T_W_o = ph.T_W_o()
        T_o_W = se3.invert(T_W_o)
        T_W_pallet = ph.T_W_body("pallet")
        T_o_pallet = T_o_W @ T_W_pallet
        T_o_fork = T_o_W @ ph.T_W_site("fork")
        c = ph.contacts()
        st = self.true_state()
        T_W_S = ph.T_W_surface()
        bottom_W = se3.transform_points(T_W_pallet, np.array([[0.0, 0.0, -p.height_m]]))[0]
        p_S = se3.transform_points(se3.invert(T_W_S), bottom_W[None])[0]
        if self._touchdown_time is None and c.pallet_surface_n > self.cfg.sim.touchdown_force_n:
            self._touchdown_time = self.t
            self._touchdown_p_S = p_S
        if self._touchdown_p_S is not None:
            disp_xy = p_S[:2] - self._touchdown_p_S[:2]
        else:
            disp_xy = np.zeros(2)
        tip_o = se3.transform_points(T_o_fork, np.array([[kin.geometry.tine_length, 0.0, 0.0]]))[0]
        tip_P = se3.transform_points(se3.invert(T_o_pallet), tip_o[None])[0]
        carried = kin.T_o_pallet(st)
        pp, fp = se3.pitch(T_o_pallet), se3.pitch(T_o_fork)
        pr, fr = se3.roll(T_o_pallet), se3.roll(T_o_fork)
        return GroundTruth(
            t=self.t,
            T_o_pallet=T_o_pallet,
            pallet_pitch=pp,
            pallet_roll=pr,
            T_o_fork=T_o_fork,
            fork_pitch=fp,
            fork_roll=fr,
            tilt=st.tilt,
            fork_height=st.fork_height,
            reach=st.reach,
            chassis_x=st.odometry,
            relative_tilt=pp - fp,
            relative_roll=pr - fr,
            height_offset=float(T_o_pallet[2, 3] - carried[2, 3]),
            touched_down=self._touchdown_time is not None,
            touchdown_time=self._touchdown_time,
            pallet_displacement=float(np.hypot(*disp_xy)),
            pallet_displacement_xy=disp_xy,
            tip_clearance=float(-p.length_m / 2.0 - tip_P[0]),
            limit_switch=st.limit_switch,
            switch_force=ph.switch_force(),
            heel_force=c.heel_n,
            tip_force=c.tip_n,
            tine_pallet_force=c.tine_pallet_n,
            pallet_surface_force=c.pallet_surface_n,
            lift_force=ph.lift_force(),
            surface_pitch=ph.surface_pitch(),
            max_penetration=c.max_penetration_m,
            load_penetration=c.load_penetration_m,
        )


def _next_multiple(k: int, n: int) -> int:
    return (k // n + 1) * n


def make_env(
    scenario: Scenario | str,
    cfg: Config | None = None,
    *,
    overrides: Iterable[str] | Mapping[str, Any] = (),
    seed: int | None = None,
    camera_backend: str | None = None,
    camera: bool = True,
) -> UnloadEnv:
    """``UnloadEnv(cfg or load_config(), scenario, ...)``."""
    if cfg is None:
        from ..config import load_config

        cfg = load_config()
    return UnloadEnv(cfg, scenario, overrides=overrides, seed=seed, camera_backend=camera_backend, camera=camera)


# --------------------------------------------------------------------------------------
# episodes
# --------------------------------------------------------------------------------------
_TRUTH_SERIES = (
    "fork_height", "tilt", "reach", "chassis_x", "pallet_pitch", "pallet_roll", "fork_pitch", "relative_tilt",
    "relative_roll", "height_offset", "pallet_displacement", "tip_clearance", "switch_force", "heel_force",
    "tip_force", "tine_pallet_force", "pallet_surface_force", "lift_force", "surface_pitch", "max_penetration",
    "load_penetration",
)


@dataclass
class EpisodeLog:
    """Time series of one episode (one row per controller call) and its summary.

    Series (NumPy arrays of equal length, SI units, radians):

    - ``t``; ``truth[name]`` for every scalar field of :class:`GroundTruth` listed in
      ``EpisodeLog.TRUTH_SERIES`` (``truth["pallet_displacement"]`` is the drag metric);
      ``truth_limit_switch`` and ``truth_touched_down`` (bool);
    - the truck state the controller saw: ``state_fork_height``, ``state_tilt``,
      ``state_reach``, ``state_odometry`` (NaN where no state arrived), ``state_limit_switch``
      (bool; False where none arrived) and ``state_valid``;
    - ``camera_frame`` (bool: a frame arrived this step) and ``camera_stamp`` (NaN if not);
    - the command issued: ``cmd_lift_velocity``, ``cmd_tilt_reference``,
      ``cmd_drive_velocity``, ``cmd_phase`` (list of :class:`Phase` values as strings).

    Summary: ``end_reason`` ("done" | "halted" | "timeout"), ``final_phase``, ``halt_reason``,
    ``duration_s``, ``touchdown_time_s``, ``withdraw_start_s`` / ``done_time_s`` (None if never),
    ``drag_m`` (largest in-plane displacement of the pallet on the surface after the
    withdrawal started, relative to where it was then; None if there was no withdrawal),
    ``max_displacement_m`` (since touchdown), ``final_displacement_m``, ``max_penetration_m``,
    ``final_truth`` (the last :class:`GroundTruth`).
    """

    TRUTH_SERIES = _TRUTH_SERIES

    scenario: str | None
    seed: int
    t: np.ndarray
    truth: dict[str, np.ndarray]
    truth_limit_switch: np.ndarray
    truth_touched_down: np.ndarray
    state_fork_height: np.ndarray
    state_tilt: np.ndarray
    state_reach: np.ndarray
    state_odometry: np.ndarray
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
    withdraw_start_s: float | None
    done_time_s: float | None
    drag_m: float | None
    max_displacement_m: float
    final_displacement_m: float
    max_penetration_m: float
    final_truth: GroundTruth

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
            "max_displacement_m": self.max_displacement_m,
            "final_displacement_m": self.final_displacement_m,
            "max_penetration_m": self.max_penetration_m,
            "final_fork_tilt_deg": math.degrees(f.tilt),
            "final_true_relative_tilt_deg": math.degrees(f.relative_tilt),
            "final_pallet_pitch_deg": math.degrees(f.pallet_pitch),
            "final_surface_pitch_deg": math.degrees(f.surface_pitch),
            "final_tip_clearance_m": f.tip_clearance,
        }

    def displacement_since(self, t0: float) -> float:
        """Largest in-plane distance (m) the pallet moved on the surface after ``t0``,
        measured from where it was at ``t0``."""
        i0 = int(np.searchsorted(self.t, t0))
        if i0 >= len(self.t):
            return 0.0
        xy = self._disp_xy[i0:]
        return float(np.max(np.hypot(*(xy - xy[0]).T)))

    _disp_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)


class _Rows:
    """What the log keeps of each step: everything but the point cloud (4.4 MB a frame)."""

    def __init__(self):
        self.rows: list[tuple[Observation, ForkCommand]] = []

    def add(self, obs: Observation, cmd: ForkCommand) -> None:
        has_frame = obs.cloud is not None
        light = Observation(t=obs.t, state=obs.state, cloud=None, cloud_stamp=obs.cloud_stamp, truth=obs.truth)
        self.rows.append((light, cmd, has_frame))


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
    final_cmd: ForkCommand | None = None
    while True:
        cmd = controller.step(obs.t, obs.state, obs.cloud)
        if not isinstance(cmd, ForkCommand):
            raise TypeError(f"controller returned {type(cmd).__name__}, not ForkCommand")
        rows.add(obs, cmd)
        recorder.on_step(obs, cmd)
        if cmd.phase in (Phase.DONE, Phase.HALTED):
            end_reason = "done" if cmd.phase is Phase.DONE else "halted"
            final_cmd = cmd
            break
        if obs.t + 1e-9 >= max_time_s:
            final_cmd = cmd
            break
        obs = env.step(cmd)
    if end_reason != "timeout":
        hold = ForkCommand.hold(final_cmd.tilt_reference, final_cmd.phase, final_cmd.halt_reason)
        t_end = obs.t + tail_s
        while obs.t + 1e-9 < t_end:
            obs = env.step(hold)
            rows.add(obs, hold)
            recorder.on_step(obs, hold)
    log = _make_log(env, rows.rows, end_reason, final_cmd)
    recorder.on_end(log)
    return log


def _make_log(env: UnloadEnv, rows3, end_reason: str, final_cmd: ForkCommand) -> EpisodeLog:
    rows = [(o, c) for o, c, _ in rows3]
    n = len(rows)
    t = np.array([o.t for o, _ in rows])
    truth = {k: np.array([getattr(o.truth, k) for o, _ in rows], dtype=np.float64) for k in _TRUTH_SERIES}

    def state_series(attr):
        return np.array([getattr(o.state, attr) if o.state is not None else np.nan for o, _ in rows])

    phases = [c.phase.value for _, c in rows]
    withdraw = next((o.t for o, c in rows if c.phase is Phase.WITHDRAWING), None)
    done = next((o.t for o, c in rows if c.phase is Phase.DONE), None)
    disp_xy = np.array([o.truth.pallet_displacement_xy for o, _ in rows]).reshape(n, 2)
    last = rows[-1][0].truth
    log = EpisodeLog(
        scenario=env.scenario.name if env.scenario is not None else None,
        seed=env.seed,
        t=t,
        truth=truth,
        truth_limit_switch=np.array([o.truth.limit_switch for o, _ in rows], dtype=bool),
        truth_touched_down=np.array([o.truth.touched_down for o, _ in rows], dtype=bool),
        state_fork_height=state_series("fork_height"),
        state_tilt=state_series("tilt"),
        state_reach=state_series("reach"),
        state_odometry=state_series("odometry"),
        state_limit_switch=np.array([bool(o.state.limit_switch) if o.state is not None else False for o, _ in rows]),
        state_valid=np.array([o.state is not None for o, _ in rows], dtype=bool),
        camera_frame=np.array([f for _, _, f in rows3], dtype=bool),
        camera_stamp=np.array([o.cloud_stamp if o.cloud_stamp is not None else np.nan for o, _ in rows]),
        cmd_lift_velocity=np.array([c.lift_velocity for _, c in rows]),
        cmd_tilt_reference=np.array([c.tilt_reference for _, c in rows]),
        cmd_drive_velocity=np.array([c.drive_velocity for _, c in rows]),
        cmd_phase=phases,
        end_reason=end_reason,
        final_phase=final_cmd.phase.value,
        halt_reason=final_cmd.halt_reason,
        duration_s=float(t[-1]),
        touchdown_time_s=last.touchdown_time,
        withdraw_start_s=withdraw,
        done_time_s=done,
        drag_m=None,
        max_displacement_m=float(truth["pallet_displacement"].max()),
        final_displacement_m=float(truth["pallet_displacement"][-1]),
        max_penetration_m=float(truth["max_penetration"].max()),
        final_truth=last,
        _disp_xy=disp_xy,
    )
    if withdraw is not None:
        log.drag_m = log.displacement_since(withdraw)
    return log
