"""The unloading environment: owns time; samples the sensors; applies commands.

Time
----
The physics runs at ``sim.physics_hz``. :meth:`UnloadEnv.step` advances one controller
period (``1 / sim.control_hz``, 20 ms by default). Within it, the truck state is sampled
every ``1 / sim.truck_state_hz`` and the camera every ``1 / camera.rate_hz``, each on a
physics step (with ``sensors:`` configured, every sensor at its own rate on the physics
steps that are a multiple of all their periods' greatest common divisor); an
:class:`Observation` carries what arrived since the previous step
(``state`` / ``frame`` are ``None`` when nothing new arrived). Every period is a whole
number of physics steps (:func:`palletrack.config.steps_per_period`, the one rate check).

What a command does to the servos is in :mod:`.actuators`, how the sensors see the
physics in :mod:`.sensors`, the ground truth in :mod:`.truth`, episodes in :mod:`.episode`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import numpy as np

from ..config import Config, steps_per_period
from ..control import ForkCommand
from ..kinematics import ForkState, make_camera, make_sensors
from ..tracking import Frame
from .actuators import CommandShaper, ServoReferences
from .camera import DepthCamera
from .model import build_scene
from .physics import Physics
from .rig import RigFeed, SensorRig, make_sensor_rig
from .scenarios import Scenario, get_scenario, scenario_config
from .sensors import CameraFeed, TruckStateSensor
from .truth import GroundTruth, TruthMeter

__all__ = ["Observation", "UnloadEnv", "make_env"]


@dataclass(frozen=True)
class Observation:
    """One controller step's worth of sensing.

    ``state``: the truck state that arrived during this step (None if none did), stamped
    with its receive time (the simulated time) and the truck's own clock; ``frame``: the
    newest camera frame that arrived during this step (None if none did), stamped with its
    capture time (with ``sensors:`` configured: the newest frame of any sensor, the other
    sensors' newest in ``frame.others``); ``truth``: ground truth at ``t`` (for logs and tests, never for a
    controller).
    """

    t: float
    state: ForkState | None
    frame: Frame | None
    truth: GroundTruth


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
    camera : False leaves the camera out (``env.camera`` is None, ``obs.frame`` always None).
        With ``sensors:`` configured, the feed is every listed sensor
        (:class:`~palletrack.sim.rig.RigFeed`) instead of the mast camera ``rgbd``;
        ``env.camera`` is then None and ``env.rig`` holds the sensors.

    Usage::

        env = UnloadEnv(load_config(), "paper-sim-1")
        obs = env.reset()
        while ...:
            obs = env.step(controller.step(obs.t, obs.state, obs.frame))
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
        if scenario is not None or overrides:
            cfg = scenario_config(cfg, scenario, overrides)
        self.cfg = cfg
        self.seed = int(seed if seed is not None else (scenario.seed if scenario is not None else 0))
        s = cfg.sim
        self.n_control = steps_per_period(s.physics_hz, s.control_hz, "sim.control_hz")
        self.n_state = steps_per_period(s.physics_hz, s.truck_state_hz, "sim.truck_state_hz")
        self.n_camera = _camera_steps(cfg)
        seq = np.random.SeedSequence(self.seed)
        build_seed, self._noise_seed = seq.spawn(2)
        self.scene = build_scene(cfg, int(build_seed.generate_state(1)[0]))
        self.physics = Physics(self.scene)
        self.kin = self.scene.kin
        self.intrinsics = make_camera(cfg)
        self.dt = 1.0 / s.physics_hz
        self.control_period = self.n_control * self.dt
        self.camera: DepthCamera | None = None
        self.feed: CameraFeed | RigFeed | None = None
        self.rig: SensorRig | None = None
        if camera and cfg.sensors:
            self.rig = make_sensor_rig(cfg, self.physics.model, self.physics.data, camera_backend or s.camera.backend)
            self.feed = RigFeed(self.rig, s.faults)
        elif camera:
            cam = s.camera
            self.camera = DepthCamera(
                self.physics.model,
                self.physics.data,
                self.intrinsics,
                backend=camera_backend or cam.backend,
                noise_sigma_m=cam.noise_sigma_m,
                noise_sigma_fraction=cam.noise_sigma_fraction,
                invalid_fraction=cam.invalid_fraction,
                nfov_mask=cam.nfov_mask,
                raycast_threads=cam.raycast_threads,
            )
            self.feed = CameraFeed(self.camera, s.faults)
        self.camera_enabled = camera
        self.truck_sensor = TruckStateSensor(self.physics, s.sensors, s.faults, s.limit_switch.threshold_n)
        self.actuators = CommandShaper(s, self.kin.geometry, self.control_period)
        self.truth_meter = TruthMeter(self.physics, self.scene)
        self._k = 0
        self._ready = False

    # --- life cycle ------------------------------------------------------------------
    def close(self) -> None:
        if self.camera is not None:
            self.camera.close()
        if self.rig is not None:
            self.rig.close()

    def __enter__(self) -> "UnloadEnv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def t(self) -> float:
        """Episode time (s); 0 at the end of :meth:`reset`."""
        return self._k * self.dt

    @property
    def camera_backend(self) -> str | None:
        """The depth camera's backend (``renderer`` | ``raycast``; None without a camera)."""
        cam = self.camera if self.camera is not None else self._rig_camera()
        return cam.backend if cam is not None else None

    def _rig_camera(self) -> DepthCamera | None:
        """The first depth camera of the rig (None without one)."""
        if self.rig is None:
            return None
        return next((d for d in self.rig.devices.values() if isinstance(d, DepthCamera)), None)

    @property
    def camera_fallback_reason(self) -> str | None:
        """Why ``auto`` fell back to ray casting (None if it did not)."""
        cam = self.camera if self.camera is not None else self._rig_camera()
        return cam.fallback_reason if cam is not None else None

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
        self._apply(self.actuators.reset(self.scene.layout.state0))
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
        rng = np.random.default_rng(self._noise_seed if seed is None else seed)
        self.truck_sensor.reset(rng)
        self.truth_meter.reset()
        self._ready = True
        state = self.truck_sensor.sample(0.0)
        frame = None
        if self.feed is not None:
            self.feed.reset(rng)
            self.feed.capture(0.0)
            frame = self.feed.arrived(0.0)
        return Observation(t=0.0, state=state, frame=frame, truth=self.truth_meter.measure(0.0))

    # --- stepping --------------------------------------------------------------------
    def _apply(self, ref: ServoReferences) -> None:
        self.physics.set_controls(drive=ref.drive, reach=ref.reach, lift=ref.lift, tilt=ref.tilt)

    def step(self, command: ForkCommand) -> Observation:
        """Apply ``command`` and advance one controller period."""
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        self._apply(self.actuators.take(command))
        ph = self.physics
        k_end = self._k + self.n_control
        state = None
        while self._k < k_end:
            nxt = min(k_end, _next_multiple(self._k, self.n_state))
            if self.feed is not None:
                nxt = min(nxt, _next_multiple(self._k, self.n_camera))
            ph.step(nxt - self._k)
            self._k = nxt
            if self._k % self.n_state == 0:
                sampled = self.truck_sensor.sample(self.t)  # None: it did not arrive
                if sampled is not None:
                    state = sampled
            if self.feed is not None and self._k % self.n_camera == 0:
                self.feed.capture(self.t)
        frame = self.feed.arrived(self.t) if self.feed is not None else None
        return Observation(t=self.t, state=state, frame=frame, truth=self.truth_meter.measure(self.t))

    def true_state(self) -> ForkState:
        """The truck state without noise, now (odometry = true chassis travel)."""
        st = self.physics.true_state()
        return ForkState(reach=st.reach, fork_height=st.fork_height, tilt=st.tilt, limit_switch=st.limit_switch,
                         odometry=st.odometry, stamp=self.t, truck_stamp=self.t)


def _camera_steps(cfg: Config) -> int:
    """Physics steps between camera instants: the mast camera's period, or with ``sensors:``
    the greatest common divisor of every sensor's (each must be whole physics steps)."""
    hz = cfg.sim.physics_hz
    if not cfg.sensors:
        return steps_per_period(hz, cfg.camera.rate_hz, "camera.rate_hz")
    steps = [steps_per_period(hz, s.rate_hz, f"sensors.{s.name}.rate_hz") for s in make_sensors(cfg)]
    return math.gcd(*steps)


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
