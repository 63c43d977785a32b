"""Sensor models: the truck state the truck reports, and the camera's stamped frames.

Both read the physics at the instant the time loop samples them and add what a real sensor
adds: Gaussian noise, odometry that integrates its own errors, stamps, and the faults of
``sim.faults``. A state is stamped with the time it reaches the controller (``stamp``: the
simulated time, the controller's clock) and with the truck's own clock (``truck_stamp``).
A frame is stamped with its capture time and reaches the controller when it arrives.

Fault windows are ``[start, end)`` in simulated seconds from the run's start.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import FaultConfig, TruckSensorConfig
from ..kinematics import ForkState
from ..tracking import Frame
from .camera import DepthCamera
from .physics import Physics

__all__ = ["TruckStateSensor", "CameraFeed", "in_window"]


def in_window(window: tuple[float, float] | None, t: float) -> bool:
    """``t`` lies in the fault window ``[start, end)`` (None: no window)."""
    return window is not None and window[0] <= t < window[1]


class TruckStateSensor:
    """The truck's report of its joints, limit switch and odometry.

    Noise per sample (``sim.sensors``): Gaussian on reach, fork height and tilt; the
    odometry integrates each increment of the true chassis travel times
    ``1 - odometry_slip_fraction`` plus Gaussian noise proportional to the increment.

    Faults (``sim.faults``): the odometry increments are scaled by ``odometry_scale`` and
    stop from ``odometry_freeze_at_s``; the limit switch reads ``limit_switch_stuck`` from
    ``limit_switch_stuck_at_s``; ``tilt_sensor_bias_deg`` is added to the tilt;
    ``state_clock_offset_s`` to the truck's own stamp; no state arrives in
    ``state_dropout_s`` (the truck still counts its odometry meanwhile).
    """

    def __init__(self, physics: Physics, sensors: TruckSensorConfig, faults: FaultConfig, switch_threshold_n: float):
        self.physics = physics
        self.cfg = sensors
        self.faults = faults
        self.switch_threshold_n = switch_threshold_n
        self._tilt_bias = math.radians(faults.tilt_sensor_bias_deg)
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.odometry = 0.0
        self._last_x = self.physics.chassis_x()

    def sample(self, t: float) -> ForkState | None:
        """The state the truck measures at ``t``; None if it does not arrive (dropout)."""
        s, f, ph, rng = self.cfg, self.faults, self.physics, self.rng
        x = ph.chassis_x()
        dx = x - self._last_x
        self._last_x = x
        increment = dx * (1.0 - s.odometry_slip_fraction) + s.odometry_noise_fraction * abs(dx) * rng.standard_normal()
        if f.odometry_freeze_at_s is None or t < f.odometry_freeze_at_s:
            self.odometry += increment * f.odometry_scale
        switch = ph.switch_force() > self.switch_threshold_n
        if f.limit_switch_stuck is not None and t >= f.limit_switch_stuck_at_s:
            switch = f.limit_switch_stuck == "on"
        state = ForkState(
            reach=ph.reach() + s.reach_noise_m * rng.standard_normal(),
            fork_height=ph.fork_height() + s.fork_height_noise_m * rng.standard_normal(),
            tilt=ph.tilt() + self._tilt_bias + math.radians(s.tilt_noise_deg) * rng.standard_normal(),
            limit_switch=switch,
            odometry=self.odometry,
            stamp=t,
            truck_stamp=t + f.state_clock_offset_s,
        )
        return None if in_window(f.state_dropout_s, t) else state


class CameraFeed:
    """Frames of the depth camera: captured at the camera's instants, delivered on arrival.

    :meth:`capture` renders a frame stamped with its capture time; :meth:`arrived` hands
    over the newest frame that has arrived by then (older undelivered ones are superseded,
    as a driver that keeps only the latest frame would).

    Faults (``sim.faults``): nothing is captured in ``camera_dropout_s``; in
    ``camera_freeze_s`` every frame repeats the last image captured before the window (or
    the window's first) with a new stamp and number; a frame captured at t arrives at
    t + ``camera_latency_s``, still stamped t.
    """

    def __init__(self, camera: DepthCamera, faults: FaultConfig):
        self.camera = camera
        self.faults = faults
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.seq = 0
        self._pending: list[tuple[float, Frame]] = []
        self._last_points: np.ndarray | None = None
        self._frozen: np.ndarray | None = None

    def capture(self, t: float) -> None:
        f = self.faults
        if in_window(f.camera_dropout_s, t):
            return
        if in_window(f.camera_freeze_s, t):
            if self._frozen is None:
                self._frozen = self._last_points if self._last_points is not None else self.camera.cloud(self.rng)
            points = self._frozen
        else:
            self._frozen = None
            points = self.camera.cloud(self.rng)
        self._last_points = points
        self._pending.append((t + f.camera_latency_s, Frame(points_C=points, stamp=t, sensor="camera", seq=self.seq)))
        self.seq += 1

    def arrived(self, t: float) -> Frame | None:
        ready = [f for arrival, f in self._pending if arrival <= t + 1e-9]
        self._pending = [(a, f) for a, f in self._pending if a > t + 1e-9]
        return ready[-1] if ready else None
