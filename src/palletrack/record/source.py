"""A bag as a source of depth frames and truck states, under configurable topic names.

``palletrack replay``/``frames`` read three topics, named by ``--topics`` (defaults: what
``--record`` writes, which is also what the Azure Kinect ROS driver publishes):

- ``depth`` (``/camera/depth/image_raw``): ``sensor_msgs/Image`` 16UC1/mono16 (mm) or 32FC1 (m);
- ``info`` (``/camera/depth/camera_info``): ``sensor_msgs/CameraInfo``; the frames are
  unprojected with its K and distortion (``plumb_bob``, ``rational_polynomial``), which must
  match the config's camera (``camera.*``; the error names both);
- ``state`` (``/truck/state``): ``palletrack_msgs/TruckState``, or ``sensor_msgs/JointState``
  mapped onto :class:`~palletrack.kinematics.ForkState` by ``--joints`` (see :class:`JointMap`).

A topic that is needed and absent is a one-line :class:`ReplayError` listing the topics present.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .messages import Messages, make_typestore

__all__ = ["ReplayError", "TopicMap", "JointMap", "RecordedBag", "FRAME_FLOAT_TOPIC"]

#: the exact simulated depth a ``--record`` bag holds beside the 16UC1 image
FRAME_FLOAT_TOPIC = "/camera/depth/image_float"
TRUCK_STATE_TYPE = "palletrack_msgs/msg/TruckState"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"


class ReplayError(Exception):
    """A source that cannot be replayed (one line: what is wrong, what was found)."""


def _pairs(text: str, option: str) -> dict[str, str]:
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ReplayError(f"{option}: {item!r} is not KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


@dataclass(frozen=True)
class TopicMap:
    """The topic names of the depth image, its camera info and the truck state.

    ``depth=None``: the default, preferring the exact 32FC1 image of a ``--record`` bag.
    """

    depth: str | None = None
    info: str = "/camera/depth/camera_info"
    state: str = "/truck/state"

    @classmethod
    def parse(cls, text: str | None) -> "TopicMap":
        """``depth=/k4a/depth/image_raw,info=/k4a/depth/camera_info,state=/forklift/joint_states``."""
        if not text:
            return cls()
        pairs = _pairs(text, "--topics")
        unknown = set(pairs) - {"depth", "info", "state"}
        if unknown:
            raise ReplayError(f"--topics: unknown key(s) {', '.join(sorted(unknown))} (depth, info, state)")
        bad = [v for v in pairs.values() if not v.startswith("/")]
        if bad:
            raise ReplayError(f"--topics: topic names start with '/': {', '.join(bad)}")
        return cls(**pairs)


_FIELDS = ("reach", "fork_height", "tilt", "limit_switch", "odometry")


@dataclass(frozen=True)
class JointMap:
    """Which ``sensor_msgs/JointState`` joint gives which :class:`ForkState` field.

    ``--joints reach=reach_joint,fork_height=lift_joint,tilt=-mast_tilt``: ``position`` of the
    named joint, in SI units as ROS has them (prismatic m, revolute rad); a leading ``-``
    negates it (palletrack's tilt is a rotation about the truck's left axis, positive lowers
    the tips). ``reach``, ``fork_height`` and ``tilt`` are required; ``limit_switch``
    (``position > 0.5``) and ``odometry`` are optional: without them the load counts as
    carried (switch on) and the chassis as standing (0.0). Unmapped fields default to a
    joint of the field's own name.
    """

    names: dict[str, str] = field(default_factory=lambda: {f: f for f in _FIELDS})

    @classmethod
    def parse(cls, text: str | None) -> "JointMap":
        pairs = _pairs(text or "", "--joints")
        unknown = set(pairs) - set(_FIELDS)
        if unknown:
            raise ReplayError(f"--joints: unknown field(s) {', '.join(sorted(unknown))} ({', '.join(_FIELDS)})")
        return cls({**{f: f for f in _FIELDS}, **pairs})

    def state(self, msg, topic: str):
        from ..kinematics import ForkState

        pos = dict(zip(msg.name, np.asarray(msg.position, dtype=np.float64)))

        def get(f: str, required: bool):
            name = self.names[f]
            sign, name = (-1.0, name[1:]) if name.startswith("-") else (1.0, name)
            if name in pos:
                return sign * float(pos[name])
            if required:
                raise ReplayError(f"{topic}: no joint {name!r} for {f} (joints present: {', '.join(msg.name) or 'none'}; "
                                  f"map them with --joints {f}=NAME)")
            return None

        ls, odo = get("limit_switch", False), get("odometry", False)
        return ForkState(reach=get("reach", True), fork_height=get("fork_height", True), tilt=get("tilt", True),
                         limit_switch=bool(ls is None or ls > 0.5), odometry=0.0 if odo is None else odo,
                         stamp=Messages.seconds(msg.header))


def truck_state(msg):
    """A ``palletrack_msgs/TruckState`` as the :class:`ForkState` it was made of."""
    from ..kinematics import ForkState

    return ForkState(reach=msg.reach, fork_height=msg.fork_height, tilt=msg.tilt, limit_switch=bool(msg.limit_switch),
                     odometry=msg.odometry, stamp=Messages.seconds(msg.header), truck_stamp=msg.truck_stamp)


def _bag_dir(path: Path) -> Path:
    path = Path(path)
    if path.is_file() and path.suffix == ".mcap":
        path = path.parent
    if not (path / "metadata.yaml").is_file():
        raise ReplayError(f"{path}: not a ROS 2 bag directory (no metadata.yaml)")
    return path


class RecordedBag:
    """The messages of a bag, by topic, deserialized: ``topics[name] -> [(log_ns, msg)]``."""

    def __init__(self, path: Path | str, wanted: set[str] | None = None, topics: TopicMap | None = None):
        """``wanted``: the topics to read (None: all); ``topics``: read its depth topic too."""
        from rosbags.rosbag2 import Reader
        from rosbags.rosbag2.errors import ReaderError

        self.path = _bag_dir(Path(path))
        self.ts = make_typestore()
        self.topics: dict[str, list] = {}
        try:
            with Reader(self.path) as reader:
                self.present = {c.topic: c.msgtype for c in reader.connections if c.msgcount > 0}
                if wanted is not None and topics is not None:
                    wanted = {*wanted, self.depth_topic(topics)}
                conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
                for conn, t_ns, raw in reader.messages(connections=conns):
                    msg = self.ts.deserialize_cdr(raw, conn.msgtype)
                    self.topics.setdefault(conn.topic, []).append((t_ns, msg))
        except ReaderError as exc:
            raise ReplayError(f"{self.path}: cannot read the bag: {exc}") from exc
        except KeyError as exc:  # a message type the typestore does not know
            raise ReplayError(f"{self.path}: message type {exc} unknown (ROS 2 Humble types and palletrack_msgs)") from exc

    def need(self, topic: str, what: str = "") -> list:
        if topic not in self.topics:
            listed = ", ".join(sorted(self.present)) or "none"
            hint = f" ({what})" if what else ""
            raise ReplayError(f"{self.path}: no messages on {topic}{hint} (topics present: {listed})")
        return self.topics[topic]

    # --- the three inputs ---------------------------------------------------------------
    def depth_topic(self, topics: TopicMap) -> str:
        if topics.depth is not None:
            return topics.depth
        return FRAME_FLOAT_TOPIC if FRAME_FLOAT_TOPIC in self.present else "/camera/depth/image_raw"

    def frames(self, topics: TopicMap) -> list:
        """``[(log_ns, Image)]`` of the depth topic, in log order."""
        topic = self.depth_topic(topics)
        frames = self.need(topic, "depth images; name the topic with --topics depth=...")
        if self.present[topic] != "sensor_msgs/msg/Image":
            raise ReplayError(f"{self.path}: {topic} is {self.present[topic]}, not sensor_msgs/msg/Image")
        return frames

    def unprojector(self, topics: TopicMap, cfg):
        """The camera info's rays (K and distortion), checked against the config's camera."""
        from ..kinematics import make_camera

        return self.unprojector_of(topics.info, make_camera(cfg))

    def unprojector_of(self, info_topic: str, expected):
        """The rays of the camera info on ``info_topic``, checked against ``expected`` (intrinsics)."""
        from ..deploy.camera import CameraMismatch, Unprojector, check_intrinsics, intrinsics_from_info

        msgs = self.need(info_topic, "sensor_msgs/CameraInfo; name the topic with --topics info=...")
        info = msgs[0][1]
        if self.present[info_topic] != "sensor_msgs/msg/CameraInfo":
            raise ReplayError(f"{self.path}: {info_topic} is {self.present[info_topic]}, not sensor_msgs/msg/CameraInfo")
        try:
            got = intrinsics_from_info(info, (expected.min_depth, expected.max_depth))
            check_intrinsics(info_topic, got, expected)
            return Unprojector(got, info.distortion_model, tuple(float(x) for x in info.d))
        except CameraMismatch as exc:
            raise ReplayError(f"{self.path}: {exc}") from exc

    def states(self, topics: TopicMap, joints: JointMap | None = None) -> list:
        """``[(log_ns, ForkState)]`` of the state topic (TruckState or JointState)."""
        msgs = self.need(topics.state, "the truck state; name the topic with --topics state=...")
        kind = self.present[topics.state]
        if kind == TRUCK_STATE_TYPE:
            return [(t, truck_state(m)) for t, m in msgs]
        if kind == JOINT_STATE_TYPE:
            joints = joints or JointMap()
            return [(t, joints.state(m, topics.state)) for t, m in msgs]
        raise ReplayError(f"{self.path}: {topics.state} is {kind}; a truck state is {TRUCK_STATE_TYPE} or {JOINT_STATE_TYPE}")


def depth_m(msg) -> np.ndarray:
    """An Image message to (H, W) float32 planar depth in metres, NaN invalid."""
    from ..deploy.ros_msgs import CdrError, image_depth_m

    try:
        return image_depth_m(msg)
    except CdrError as exc:
        raise ReplayError(str(exc)) from exc


def stamp_s(msg) -> float:
    s = Messages.seconds(msg.header)
    if not math.isfinite(s):
        raise ReplayError(f"a message without a finite header stamp: {msg.header}")
    return s
