"""Every configured sensor in the simulator: a depth camera or a LiDAR per ``sensors:`` entry.

:func:`make_sensor_rig` builds, for each sensor of ``cfg.sensors``, a
:class:`~palletrack.sim.camera.DepthCamera` on its MJCF camera ``sensor_<name>`` (the
simulator's depth noise, ``sim.camera``) or a :class:`~palletrack.sim.lidar.SimLidar` on its
site (its own ``lidar.noise_sigma_m`` / ``dropout_fraction``). :meth:`SensorRig.capture`
takes one cloud of each sensor whose period has come round, as stamped
:class:`~palletrack.tracking.Frame` objects named after the sensor. With ``sensors:`` empty
the rig is empty: the mast camera ``rgbd`` is the environment's own camera, as before.

:class:`RigFeed` is the environment's camera feed when ``sensors:`` is set: it captures the
rig and delivers what arrived in one controller step as one :class:`Frame` (the newest) whose
``others`` are the other sensors' newest frames, each with its own stamp.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from dataclasses import replace

from ..config.sim import FaultConfig
from ..kinematics import Sensor, make_sensors
from ..tracking import Frame
from ..tracking.frame import FrameBundler
from .camera import DepthCamera
from .lidar import SimLidar
from .mjcf import sensor_site
from .sensors import in_window

__all__ = ["RigFeed", "SensorRig", "make_sensor_rig"]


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


class RigFeed:
    """Frames of every configured sensor: captured at each sensor's instants, delivered on
    arrival (the :class:`~palletrack.sim.sensors.CameraFeed` interface).

    Faults (``sim.faults``): ``camera_latency_s`` delays every sensor's frames (still
    stamped at capture); ``camera_dropout_s`` / ``camera_freeze_s`` act on the reference
    (first, mast) sensor, as they do on the single mast camera; ``sensors.<name>.dropout_s``
    / ``freeze_s`` on the sensor named (a frozen sensor repeats its last cloud from before
    the window, with new stamps and numbers).
    """

    def __init__(self, rig: SensorRig, faults: FaultConfig):
        if not rig.sensors:
            raise ValueError("RigFeed: the rig has no sensors (sensors: is empty)")
        self.rig = rig
        self.faults = faults
        reference = rig.sensors[0].name
        self._dropout = {n: f.dropout_s for n, f in faults.sensors.items()}
        self._freeze = {n: f.freeze_s for n, f in faults.sensors.items()}
        for windows, w in ((self._dropout, faults.camera_dropout_s), (self._freeze, faults.camera_freeze_s)):
            if w is not None:
                if windows.get(reference) is not None:
                    raise ValueError(f"sim.faults: the reference sensor {reference!r} has two windows of the same fault "
                                     "(camera_* and sensors.<name>.*)")
                windows[reference] = w
        self._bundler = FrameBundler({s.name: 1.0 / s.rate_hz for s in rig.sensors})
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._pending: list[tuple[float, Frame]] = []
        self._last: dict[str, Frame] = {}  # each sensor's newest cloud from outside a freeze
        self._bundler.reset()

    def capture(self, t: float) -> None:
        for f in self.rig.capture(t, self.rng):
            if in_window(self._dropout.get(f.sensor), t):
                continue
            if in_window(self._freeze.get(f.sensor), t) and f.sensor in self._last:
                f = replace(self._last[f.sensor], stamp=f.stamp, seq=f.seq)
            else:
                self._last[f.sensor] = f
            self._pending.append((t + self.faults.camera_latency_s, f))

    def arrived(self, t: float) -> Frame | None:
        """The frames that arrived by ``t``, bundled (:class:`~palletrack.tracking.frame.FrameBundler`,
        holding each other sensor's newest for one of its periods); None when none arrived."""
        ready = [f for arrival, f in self._pending if arrival <= t + 1e-9]
        self._pending = [(a, f) for a, f in self._pending if a > t + 1e-9]
        return self._bundler.add(ready)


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
