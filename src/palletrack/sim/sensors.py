"""Sensor models: the truck state the truck reports, and the camera's stamped frames.

Both read the physics at the instant the time loop samples them and add what a real sensor
adds: Gaussian noise, odometry that integrates its own errors, stamps. A state is stamped
with the time it reaches the controller (``stamp``: the simulated time, the controller's
clock) and with the truck's own clock (``truck_stamp``). A frame is stamped with its
capture time and reaches the controller when it arrives.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import TruckSensorConfig
from ..kinematics import ForkState
from ..tracking import Frame
from .camera import DepthCamera
from .physics import Physics

__all__ = ["TruckStateSensor", "CameraFeed"]


class TruckStateSensor:
    """The truck's report of its joints, limit switch and odometry.

    Noise per sample (``sim.sensors``): Gaussian on reach, fork height and tilt; the
    odometry integrates each increment of the true chassis travel times
    ``1 - odometry_slip_fraction`` plus Gaussian noise proportional to the increment.
    """

    def __init__(self, physics: Physics, sensors: TruckSensorConfig, switch_threshold_n: float):
        self.physics = physics
        self.cfg = sensors
        self.switch_threshold_n = switch_threshold_n
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.odometry = 0.0
        self._last_x = self.physics.chassis_x()

    def sample(self, t: float) -> ForkState:
        s, ph, rng = self.cfg, self.physics, self.rng
        x = ph.chassis_x()
        dx = x - self._last_x
        self._last_x = x
        self.odometry += dx * (1.0 - s.odometry_slip_fraction) + s.odometry_noise_fraction * abs(dx) * rng.standard_normal()
        return ForkState(
            reach=ph.reach() + s.reach_noise_m * rng.standard_normal(),
            fork_height=ph.fork_height() + s.fork_height_noise_m * rng.standard_normal(),
            tilt=ph.tilt() + math.radians(s.tilt_noise_deg) * rng.standard_normal(),
            limit_switch=ph.switch_force() > self.switch_threshold_n,
            odometry=self.odometry,
            stamp=t,
            truck_stamp=t,
        )


class CameraFeed:
    """Frames of the depth camera: captured at the camera's instants, delivered on arrival.

    :meth:`capture` renders a frame stamped with its capture time; :meth:`arrived` hands
    over the newest frame that has arrived by then (older undelivered ones are superseded,
    as a driver that keeps only the latest frame would).
    """

    def __init__(self, camera: DepthCamera):
        self.camera = camera
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.seq = 0
        self._pending: list[tuple[float, Frame]] = []

    def capture(self, t: float) -> None:
        frame = Frame(points_C=self.camera.cloud(self.rng), stamp=t, sensor="camera", seq=self.seq)
        self.seq += 1
        self._pending.append((t, frame))

    def arrived(self, t: float) -> Frame | None:
        ready = [f for arrival, f in self._pending if arrival <= t + 1e-9]
        self._pending = [(a, f) for a, f in self._pending if a > t + 1e-9]
        return ready[-1] if ready else None
