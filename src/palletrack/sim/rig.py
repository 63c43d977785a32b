"""Every configured sensor in the simulator: a depth camera or a LiDAR per ``sensors:`` entry.

:func:`make_sensor_rig` builds, for each sensor of ``cfg.sensors``, a
:class:`~palletrack.sim.camera.DepthCamera` on its MJCF camera ``sensor_<name>`` (the
simulator's depth noise, ``sim.camera``) or a :class:`~palletrack.sim.lidar.SimLidar` on its
site (its own ``lidar.noise_sigma_m`` / ``dropout_fraction``). :meth:`SensorRig.capture`
takes one cloud of each sensor whose period has come round, as stamped
:class:`~palletrack.tracking.Frame` objects named after the sensor. With ``sensors:`` empty
the rig is empty: the mast camera ``rgbd`` is the environment's own camera, as before.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from ..kinematics import Sensor, make_sensors
from ..tracking import Frame
from .camera import DepthCamera
from .lidar import SimLidar
from .mjcf import sensor_site

__all__ = ["SensorRig", "make_sensor_rig"]


class SensorRig:
    """The configured sensors' simulated devices, by name, and their frame counters."""

    def __init__(self, sensors: tuple[Sensor, ...], devices: dict[str, DepthCamera | SimLidar]):
        self.sensors = sensors
        self.devices = devices
        self._seq = {s.name: 0 for s in sensors}
        self._next = {s.name: 0.0 for s in sensors}

    def close(self) -> None:
        for d in self.devices.values():
            if isinstance(d, DepthCamera):
                d.close()

    def cloud(self, name: str, rng: np.random.Generator | None) -> np.ndarray:
        """One cloud of sensor ``name`` now (organized for a camera, (N, 3) for a LiDAR)."""
        return self.devices[name].cloud(rng)

    def capture(self, t: float, rng: np.random.Generator | None) -> list[Frame]:
        """A frame of every sensor due at ``t`` (each at its own rate, first at t = 0)."""
        frames = []
        for s in self.sensors:
            if t + 1e-9 >= self._next[s.name]:
                frames.append(Frame(points_C=self.cloud(s.name, rng), stamp=t, sensor=s.name, seq=self._seq[s.name]))
                self._seq[s.name] += 1
                self._next[s.name] = (math.floor(t * s.rate_hz + 1e-6) + 1) / s.rate_hz  # the next period after t
        return frames


def make_sensor_rig(cfg, model: mujoco.MjModel, data: mujoco.MjData, backend: str = "auto") -> SensorRig:
    """The devices of ``cfg.sensors`` in a scene built from ``cfg`` (empty without them)."""
    if not cfg.sensors:
        return SensorRig((), {})
    sensors = make_sensors(cfg)
    c = cfg.sim.camera
    devices: dict[str, DepthCamera | SimLidar] = {}
    for s in sensors:
        name = sensor_site(s.name)
        if s.camera is not None:
            devices[s.name] = DepthCamera(model, data, s.camera, backend=backend, noise_sigma_m=c.noise_sigma_m,
                                          noise_sigma_fraction=c.noise_sigma_fraction, invalid_fraction=c.invalid_fraction,
                                          name=name)
        else:
            lidar = next(x for x in cfg.sensors if x.name == s.name).lidar
            devices[s.name] = SimLidar(model, data, s.lidar, name, lidar.noise_sigma_m, lidar.dropout_fraction)
    return SensorRig(sensors, devices)
