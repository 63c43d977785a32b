"""Schemas of the point-cloud sensors: ``sensors:`` (issue 14, part 2).

Each sensor has a ``name``, a ``kind`` (``depth_camera`` or ``lidar``), intrinsics
(``camera:``, the same keys as the top-level ``camera:`` section, which it inherits when
left out) or a beam pattern (``lidar:``), and a ``mount`` on a named link of the truck's
chain: ``inr`` (the inner mast, where today's camera sits), ``o`` (the chassis) or ``tilt``
(the fork carriage after the tilt hinge), with its pose in that link.

The mount's ``rpy_deg`` (roll, pitch, yaw) orients the sensor's *body* frame (x forward,
y left, z up) in the link: ``R = Rz(yaw) Ry(pitch) Rx(roll)``, positive pitch looks down.
A LiDAR's points are given in that body frame; a depth camera's in its optical frame
(x right, y down, z forward), the body frame turned so that z looks along body x. So
``truck.camera_mount`` (``pitch_down_deg``, ``roll_deg``, ``yaw_deg``) is the mount
``link: inr, rpy_deg: [roll, pitch_down, yaw]``.

An empty or absent ``sensors:`` list means one sensor: the mast camera of ``camera:`` and
``truck.camera_mount``, named ``camera`` (:func:`configured_sensors`).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from .base import ConfigModel, SensorRange
from .core import CameraConfig

__all__ = [
    "LINKS", "SensorMountConfig", "LidarConfig", "SensorConfig", "configured_sensors", "DEFAULT_SENSOR", "info_topic_beside",
    "sensor_topics",
]

#: The links a sensor can be mounted on.
LINKS = ("o", "inr", "tilt")
#: The name of the sensor ``camera:`` describes when ``sensors:`` is empty.
DEFAULT_SENSOR = "camera"

Angle = Annotated[float, Field(ge=-180.0, le=180.0)]


class SensorMountConfig(ConfigModel):
    """Where a sensor sits: its body frame's pose in ``link`` (metres, degrees)."""

    link: str
    xyz_m: tuple[float, float, float]
    rpy_deg: tuple[Angle, Angle, Angle] = (0.0, 0.0, 0.0)

    @field_validator("link")
    @classmethod
    def _link(cls, v: str) -> str:
        if v not in LINKS:
            raise ValueError(f"unknown link {v!r}: a sensor mounts on one of {', '.join(LINKS)}")
        return v


class LidarConfig(ConfigModel):
    """A spinning (or solid-state) LiDAR's beam pattern: one beam per vertical angle (deg,
    positive up), fired every ``horizontal_resolution_deg`` across ``horizontal_fov_deg``
    centred on the body's x axis; returns between the two ``range_m`` bounds, Gaussian
    range noise ``noise_sigma_m``, ``dropout_fraction`` of the returns lost at random, one
    sweep per ``1 / rate_hz``."""

    vertical_angles_deg: tuple[Annotated[float, Field(ge=-90.0, le=90.0)], ...] = Field(min_length=1)
    horizontal_resolution_deg: float = Field(gt=0.0, le=10.0)
    horizontal_fov_deg: float = Field(default=360.0, gt=0.0, le=360.0)
    range_m: SensorRange
    noise_sigma_m: float = Field(default=0.01, ge=0.0, le=0.2)
    dropout_fraction: float = Field(default=0.0, ge=0.0, lt=1.0)
    rate_hz: float = Field(gt=0.0, le=30.0)

    @field_validator("vertical_angles_deg")
    @classmethod
    def _distinct(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if len(set(v)) != len(v):
            raise ValueError("vertical angles must be distinct")
        return v


class SensorConfig(ConfigModel):
    name: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_]*$", max_length=40)
    kind: Literal["depth_camera", "lidar"]
    mount: SensorMountConfig
    camera: CameraConfig | None = None  # depth_camera: intrinsics (None: the top-level camera:)
    lidar: LidarConfig | None = None  # lidar: the beam pattern (required)
    # on the truck (``palletrack run`` / ``truck-sim``): the depth image's topic over zenoh, its
    # camera info beside it (None: the first sensor link.image_topic, the others /<name>/depth/image_raw)
    topic: str | None = Field(default=None, pattern=r"^/[A-Za-z0-9_/]*[A-Za-z0-9_]$")

    @model_validator(mode="after")
    def _kind(self) -> "SensorConfig":
        if self.kind == "lidar" and self.lidar is None:
            raise ValueError(f"sensor {self.name!r}: a lidar needs its beam pattern (lidar:)")
        if self.kind == "lidar" and self.camera is not None:
            raise ValueError(f"sensor {self.name!r}: a lidar takes lidar:, not camera:")
        if self.kind == "depth_camera" and self.lidar is not None:
            raise ValueError(f"sensor {self.name!r}: a depth_camera takes camera:, not lidar:")
        return self


def sensor_problems(sensors: tuple[SensorConfig, ...]) -> list[str]:
    """Cross-checks of the list (the tree reports them as ``sensors: ...``)."""
    problems = []
    names = [s.name for s in sensors]
    for name in sorted({n for n in names if names.count(n) > 1}):
        problems.append(f"sensors: duplicate sensor name {name!r} (each sensor needs its own name)")
    topics = [s.topic for s in sensors if s.topic is not None]
    for topic in sorted({t for t in topics if topics.count(t) > 1}):
        problems.append(f"sensors: two sensors on topic {topic!r} (sensors.topic: each sensor needs its own)")
    return problems


def info_topic_beside(image_topic: str) -> str:
    """The camera-info topic beside an image topic: ``/a/depth/image_raw`` -> ``/a/depth/camera_info``."""
    head, _, _ = image_topic.rstrip("/").rpartition("/")
    return f"{head}/camera_info"


def sensor_topics(cfg) -> dict[str, tuple[str, str]]:
    """Each sensor's (image topic, camera-info topic) on the truck's link, by name, in
    ``sensors:`` order: its ``topic`` and the info beside it, or by default the first (or
    only) sensor ``link.image_topic`` / ``link.info_topic`` and every other
    ``/<name>/depth/image_raw`` / ``/<name>/depth/camera_info``. Raises ``ValueError`` when
    two sensors end up on one topic."""
    out: dict[str, tuple[str, str]] = {}
    for k, s in enumerate(configured_sensors(cfg)):
        if s.topic is not None:
            image = s.topic
            info = cfg.link.info_topic if k == 0 and image == cfg.link.image_topic else info_topic_beside(image)
        elif k == 0:
            image, info = cfg.link.image_topic, cfg.link.info_topic
        else:
            image = f"/{s.name}/depth/image_raw"
            info = info_topic_beside(image)
        out[s.name] = (image, info)
    seen: dict[str, str] = {}
    for name, pair in out.items():
        for topic in pair:
            if topic in seen:
                raise ValueError(f"sensors: {seen[topic]!r} and {name!r} both on topic {topic!r} (set sensors.topic)")
            seen[topic] = name
    return out


def configured_sensors(cfg) -> tuple[SensorConfig, ...]:
    """Every sensor of a config tree, intrinsics filled in: ``cfg.sensors``, or when that is
    empty the mast camera of ``camera:`` / ``truck.camera_mount`` named ``camera``."""
    if not cfg.sensors:
        m = cfg.truck.camera_mount
        mount = SensorMountConfig(link="inr", xyz_m=m.xyz_m, rpy_deg=(m.roll_deg, m.pitch_down_deg, m.yaw_deg))
        return (SensorConfig(name=DEFAULT_SENSOR, kind="depth_camera", mount=mount, camera=cfg.camera),)
    return tuple(
        s.model_copy(update={"camera": cfg.camera}) if s.kind == "depth_camera" and s.camera is None else s for s in cfg.sensors
    )
