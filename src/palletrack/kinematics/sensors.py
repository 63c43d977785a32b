"""Point-cloud sensors anywhere on the truck: what each one is and where it sits.

A :class:`Sensor` is mounted on a link of the chain (``o``, ``inr`` or ``tilt``,
:meth:`TruckKinematics.T_o_link`) at a fixed pose ``T_link_S``; its pose in o for a truck
state is ``T_o_S = T_o_link(state) @ T_link_S`` (:meth:`Sensor.T_o_S`). A depth camera's
frame S is its optical frame (x right, y down, z forward) and it has
:class:`~palletrack.kinematics.CameraIntrinsics`; a LiDAR's frame S is its body frame
(x forward, y left, z up) and it has a :class:`LidarPattern`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import se3
from .camera import CameraIntrinsics
from .truck import ForkState, TruckKinematics, camera_intrinsics, sensor_rotation

__all__ = ["LidarPattern", "Sensor", "make_sensors", "sensor_by_name"]


@dataclass(frozen=True)
class LidarPattern:
    """A LiDAR's beams (radians, metres): one beam per ``vertical_angles`` entry (elevation,
    positive up), fired every ``horizontal_resolution`` across ``horizontal_fov`` centred
    on the body's x axis; returns between ``min_range`` and ``max_range``, with range noise
    of std ``range_sigma``."""

    vertical_angles: tuple[float, ...]
    horizontal_resolution: float
    horizontal_fov: float
    min_range: float
    max_range: float
    range_sigma: float = 0.0  # std of the range noise (m)

    def __post_init__(self) -> None:
        if not self.range_sigma >= 0:
            raise ValueError("LidarPattern: range_sigma >= 0")
        if not self.vertical_angles or not (self.horizontal_resolution > 0 and 0 < self.horizontal_fov <= 2 * math.pi):
            raise ValueError("LidarPattern: at least one beam, horizontal_resolution > 0, 0 < horizontal_fov <= 2 pi")
        if not 0 < self.min_range < self.max_range:
            raise ValueError("LidarPattern: 0 < min_range < max_range")

    @cached_property
    def azimuths(self) -> np.ndarray:
        """The firing azimuths (rad, about body z, 0 = forward); a full turn does not repeat 0."""
        full = self.horizontal_fov >= 2 * math.pi - 1e-9
        n = int(round(self.horizontal_fov / self.horizontal_resolution)) + (0 if full else 1)
        half = self.horizontal_fov / 2.0
        return np.linspace(-half, half, n, endpoint=not full)

    @cached_property
    def ray_directions(self) -> np.ndarray:
        """(beams * azimuths, 3) unit ray directions in the body frame, beam-major."""
        el = np.asarray(self.vertical_angles, dtype=np.float64)[:, None]
        az = self.azimuths[None, :]
        dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], axis=-1)
        dirs = np.ascontiguousarray(dirs.reshape(-1, 3))
        dirs.setflags(write=False)
        return dirs


@dataclass(frozen=True, eq=False)
class Sensor:
    """One configured sensor: ``name``, ``kind`` (``depth_camera`` | ``lidar``), its mount
    (``link``, ``T_link_S``), its model (``camera`` or ``lidar``) and ``rate_hz``."""

    name: str
    kind: str
    link: str
    T_link_S: np.ndarray
    rate_hz: float
    camera: CameraIntrinsics | None = None
    lidar: LidarPattern | None = None

    def __post_init__(self) -> None:
        se3.check_transform(self.T_link_S, f"sensor {self.name!r} mount")
        if (self.kind == "depth_camera") != (self.camera is not None) or (self.kind == "lidar") != (self.lidar is not None):
            raise ValueError(f"sensor {self.name!r}: a depth_camera has camera intrinsics, a lidar a beam pattern")

    @property
    def min_range(self) -> float:
        """The nearest a return can be (m): a camera's minimum depth, a LiDAR's minimum range."""
        return self.camera.min_depth if self.camera is not None else self.lidar.min_range

    def T_o_S(self, kinematics: TruckKinematics, state: ForkState) -> np.ndarray:
        """The sensor's pose in o for a truck state."""
        return kinematics.T_o_link(self.link, state) @ self.T_link_S

    def T_S_fork(self, kinematics: TruckKinematics, state: ForkState) -> np.ndarray:
        """The fork's pose in the sensor frame for a truck state."""
        return se3.invert(self.T_o_S(kinematics, state)) @ kinematics.T_o_fork(state)


def make_sensors(cfg) -> tuple[Sensor, ...]:
    """Every configured sensor (``sensors:``, or the mast camera of ``camera:``)."""
    from ..config.sensors import configured_sensors  # the schema; kinematics stays numpy otherwise

    out = []
    for s in configured_sensors(cfg):
        roll, pitch, yaw = (math.radians(a) for a in s.mount.rpy_deg)
        optical = s.kind == "depth_camera"
        T = se3.from_rt(sensor_rotation(roll, pitch, yaw, optical=optical), s.mount.xyz_m)
        if optical:
            out.append(Sensor(s.name, s.kind, s.mount.link, T, s.camera.rate_hz, camera=camera_intrinsics(s.camera)))
        else:
            b = s.lidar
            pattern = LidarPattern(
                tuple(math.radians(a) for a in b.vertical_angles_deg),
                math.radians(b.horizontal_resolution_deg),
                math.radians(b.horizontal_fov_deg),
                b.range_m[0],
                b.range_m[1],
                b.noise_sigma_m,
            )
            out.append(Sensor(s.name, s.kind, s.mount.link, T, b.rate_hz, lidar=pattern))
    return tuple(out)


def sensor_by_name(sensors: tuple[Sensor, ...], name: str) -> Sensor:
    for s in sensors:
        if s.name == name:
            return s
    raise KeyError(f"no sensor named {name!r} (configured: {', '.join(s.name for s in sensors)})")
