"""Writing a run as a ROS 2 bag (MCAP storage, zstd chunks) and the simulator's recorder.

Topics (header stamps are the data's stamps, seconds on the run's clock; the bag's log time
is the same stamp):

========================================  =====================================  ============
topic                                     type                                   when
========================================  =====================================  ============
``/camera/depth/image_raw``               sensor_msgs/Image 16UC1 (mm)           every frame
``/camera/depth/image_float``             sensor_msgs/Image 32FC1 (m, NaN)       every frame
``/camera/depth/camera_info``             sensor_msgs/CameraInfo                 every frame
``/truck/state``                          palletrack_msgs/TruckState             every state
``/palletrack/command``                   palletrack_msgs/ForkCommand            every step
``/palletrack/phase``                     palletrack_msgs/Phase                  on a change
``/palletrack/estimate``                  palletrack_msgs/TrackingEstimate       every tracker call
``/palletrack/pallet_points``             sensor_msgs/PointCloud2                every update
``/tf``                                   tf2_msgs/TFMessage                     every step
``/sim/truth``                            palletrack_msgs/SimTruth               every step
``/palletrack/config``                    std_msgs/String (effective YAML)       once
========================================  =====================================  ============

With ``sensors:`` the first (reference) sensor's frames are the ``/camera/depth/*`` ones and
every other depth camera's go beside its link topic (``/<name>/depth/image_raw``,
``image_float``, ``camera_info`` by default), a LiDAR's sweeps as ``/<name>/points``
(PointCloud2, in its frame), each frame once.

The 16UC1 image is what the Azure Kinect ROS driver publishes; the 32FC1 one holds the
simulated depth exactly, so that a replay sees bit-identical clouds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .messages import Messages, make_typestore, stamp_ns

__all__ = ["TOPICS", "BagWriter", "BagRecorder", "TrackerCallLog", "TrackerCall", "depth_mm", "sensor_bag_topics"]

TOPICS = {
    "/camera/depth/image_raw": "sensor_msgs/msg/Image",
    "/camera/depth/image_float": "sensor_msgs/msg/Image",
    "/camera/depth/camera_info": "sensor_msgs/msg/CameraInfo",
    "/truck/state": "palletrack_msgs/msg/TruckState",
    "/palletrack/command": "palletrack_msgs/msg/ForkCommand",
    "/palletrack/phase": "palletrack_msgs/msg/Phase",
    "/palletrack/estimate": "palletrack_msgs/msg/TrackingEstimate",
    "/palletrack/pallet_points": "sensor_msgs/msg/PointCloud2",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/sim/truth": "palletrack_msgs/msg/SimTruth",
    "/palletrack/config": "std_msgs/msg/String",
}


def depth_mm(z_m: np.ndarray) -> np.ndarray:
    """Planar depth (m, NaN invalid) to uint16 millimetres (0 invalid), as the Kinect driver."""
    mm = np.rint(np.nan_to_num(z_m, nan=0.0) * 1000.0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


class BagWriter:
    """A ROS 2 bag (rosbag2 metadata version 9, MCAP storage, zstd) with palletrack's topics.

    ``path`` must not exist (rosbags' rule); ``compress=False`` writes uncompressed chunks;
    ``topics``: ``{topic: msgtype}`` instead of :data:`TOPICS` (e.g. another system's names).
    """

    def __init__(self, path: Path | str, compress: bool = True, topics: dict[str, str] | None = None):
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists: a bag is written to a new directory")
        self.ts = make_typestore()
        self.msgs = Messages(self.ts)
        self._w = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._w.open()
        self.topics = dict(TOPICS if topics is None else topics)
        self._conn = {topic: self._w.add_connection(topic, t, typestore=self.ts) for topic, t in self.topics.items()}

    def write(self, topic: str, t: float, msg) -> None:
        """``msg`` on ``topic`` with log time ``t`` (s)."""
        self._w.write(self._conn[topic], stamp_ns(t), self.ts.serialize_cdr(msg, self.topics[topic]))

    def close(self) -> None:
        self._w.close()

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class TrackerCall:
    """One call of the tracker: its inputs (frame stamp, state, prior) and what it gave."""

    kind: str  # "start" | "update"
    stamp: float
    state: object
    prior_T_o_pallet: np.ndarray | None
    estimate: object | None  # TrackingEstimate for an update
    start_error: str | None
    points_C: np.ndarray | None = None  # the frame (kept only until written)


class TrackerCallLog:
    """A tracker (``TrackerLike``) that passes every call on and keeps its inputs and result.

    The replay needs the exact sequence of calls: the tracker has state (its RNG, the warm
    start), so every call counts, also those whose result the controller discarded.
    Keeping costs a list append; nothing is serialized inside the call, so the measured
    compute time (``sim.tracker_latency_s: null``) is not inflated.
    """

    def __init__(self, tracker):
        self.tracker = tracker
        self.calls: list[TrackerCall] = []

    def __getattr__(self, name):  # the tracker's other public API (reference, last_registration...)
        return getattr(self.tracker, name)

    @staticmethod
    def _stamp(state) -> float:
        # the controller hands the tracker the state at the frame's stamp, stamped so
        return math.nan if state.stamp is None else float(state.stamp)

    def start(self, points_C, state):
        try:
            out = self.tracker.start(points_C, state)
        except ValueError as exc:
            self.calls.append(TrackerCall("start", self._stamp(state), state, None, None, str(exc) or type(exc).__name__))
            raise
        self.calls.append(TrackerCall("start", self._stamp(state), state, None, None, None))
        return out  # the pallet's placement (the controller's "tracking started" event)

    def update(self, points_C, state, *, prior_T_o_pallet=None):
        est = self.tracker.update(points_C, state, prior_T_o_pallet=prior_T_o_pallet)
        prior = None if prior_T_o_pallet is None else np.array(prior_T_o_pallet, dtype=np.float64)
        self.calls.append(TrackerCall("update", self._stamp(state), state, prior, est, None, points_C))
        return est

    # several sensors (MultiSensorTracker): a call is logged at the latest frame's stamp and
    # state (the estimate's); its points are the reference sensor's frame, if it sent one
    def _frames_call(self, frames):
        latest = max(frames, key=lambda f: f.stamp)
        ref = self.tracker.sensors[0].name
        points = next((f.points for f in frames if f.sensor == ref), None)
        return latest.state, points

    def start_frames(self, frames):
        state, _ = self._frames_call(frames)
        try:
            out = self.tracker.start_frames(frames)
        except ValueError as exc:
            self.calls.append(TrackerCall("start", self._stamp(state), state, None, None, str(exc) or type(exc).__name__))
            raise
        self.calls.append(TrackerCall("start", self._stamp(state), state, None, None, None))
        return out

    def update_frames(self, frames, *, prior_T_o_pallet=None):
        est = self.tracker.update_frames(frames, prior_T_o_pallet=prior_T_o_pallet)
        state, points = self._frames_call(frames)
        prior = None if prior_T_o_pallet is None else np.array(prior_T_o_pallet, dtype=np.float64)
        self.calls.append(TrackerCall("update", self._stamp(state), state, prior, est, None, points))
        return est


class BagRecorder:
    """A :class:`~palletrack.sim.Recorder` that writes the episode to a bag at ``path``.

    ``controller``: the controller being run (its ``runner.tracker`` is wrapped in a
    :class:`TrackerCallLog` at reset, its ``events`` give the phase messages);
    ``max_points``: at most this many of the cropped points per ``/palletrack/pallet_points``.
    """

    def __init__(self, path: Path | str, controller, compress: bool = True, max_points: int = 4000):
        self.path = Path(path)
        self.ctl = controller
        self.compress = compress
        self.max_points = max_points
        self.bag: BagWriter | None = None
        self._calls: TrackerCallLog | None = None

    # --- Recorder ---------------------------------------------------------------------
    def on_reset(self, env, obs) -> None:
        from ..config import config_to_yaml

        self.close()
        self._sensors = sensor_bag_topics(env.cfg)
        extra = {topic: kind for topics, _ in self._sensors.values() for topic, kind in topics}
        self.bag = BagWriter(self.path, self.compress, topics={**TOPICS, **extra})
        self._written: dict[str, float] = {}  # each sensor's newest frame written (stamp)
        self.m = self.bag.msgs
        self.kin = env.kin
        self.intr = env.intrinsics
        if env.cfg.sensors:
            from ..kinematics import make_sensors

            self.intr = make_sensors(env.cfg)[0].camera or self.intr  # the reference camera's own
        self._rays32 = self.intr.pixel_rays.astype(np.float32)
        runner = self.ctl.runner
        if runner is not None:
            if not isinstance(runner.tracker, TrackerCallLog):
                runner.tracker = TrackerCallLog(runner.tracker)
            self._calls = runner.tracker
            self._calls.calls.clear()
        self._phase: str | None = None
        self._n_events = 0
        self._state = None
        self._est_tf = None
        self.bag.write("/palletrack/config", obs.t, self.m.string(config_to_yaml(env.cfg)))

    def on_step(self, obs, command) -> None:
        bag, m, t = self.bag, self.m, obs.t
        if obs.state is not None:
            self.write_state(t, obs.state)
        if obs.frame is not None:
            self.write_frames(t, obs.frame)
        bag.write("/palletrack/command", t, m.command(t, command))
        events = self.ctl.events
        if self.write_phase(t, command, [e for _, e in events[self._n_events:]]):
            self._n_events = len(events)
        if self._calls is not None:
            for call in self._calls.calls:
                self.write_call(t, call)
            self._calls.calls.clear()
        bag.write("/sim/truth", t, m.truth(obs.truth))
        bag.write("/tf", t, m.tf(self._transforms(obs)))

    def on_end(self, log) -> None:
        self.close()

    def close(self) -> None:
        if self.bag is not None:
            self.bag.close()
            self.bag = None

    # --- parts (also for a recorder fed without a simulator: deploy/run_record.py) -------
    def write_state(self, t: float, state) -> None:
        """``/truck/state`` at log time ``t``; ``state`` becomes the newest (:meth:`pose_transforms`)."""
        self._state = state
        self.bag.write("/truck/state", t, self.m.truck_state(state))

    def write_frame(self, t: float, frame) -> None:
        """The depth frame (``points_C`` organized (H, W, 3) in m, ``stamp`` in s) as
        ``/camera/depth/image_float`` (32FC1), ``image_raw`` (16UC1, mm) and ``camera_info``;
        with ``sensors:``, a frame of another sensor (``frame.sensor``) on that sensor's topics."""
        points_C = frame.points_C
        sensor = self._sensors.get(getattr(frame, "sensor", None))
        if sensor is not None and sensor[1] is None:  # a LiDAR sweep
            (topic, _), = sensor[0]
            self.bag.write(topic, t, self.m.points(frame.stamp, points_C.reshape(-1, 3), frame.sensor))
            return
        if points_C.ndim != 3:
            raise ValueError(f"recording needs organized (H, W, 3) frames, got shape {points_C.shape}")
        z32 = np.ascontiguousarray(points_C[..., 2], dtype=np.float32)
        m, s = self.m, frame.stamp
        if sensor is None:
            raw, flt, info, intr = "/camera/depth/image_raw", "/camera/depth/image_float", "/camera/depth/camera_info", self.intr
        else:
            (raw, _), (flt, _), (info, _) = sensor[0]
            intr = sensor[1]
        self.bag.write(flt, t, m.depth_image(s, z32, "32FC1"))
        self.bag.write(raw, t, m.depth_image(s, depth_mm(z32), "16UC1"))
        self.bag.write(info, t, m.camera_info(s, intr))

    def write_frames(self, t: float, frame) -> None:
        """``frame`` and the other sensors' frames delivered with it (``frame.others``), each
        written once (a frame that rides along again is not repeated)."""
        for f in (frame, *getattr(frame, "others", ())):
            name = getattr(f, "sensor", "camera")
            if self._written.get(name, -math.inf) >= f.stamp:
                continue
            self._written[name] = f.stamp
            self.write_frame(t, f)

    def write_phase(self, t: float, command, events: list[str]) -> bool:
        """``/palletrack/phase`` when ``command``'s phase differs from the last one written or
        there are new ``events`` (their texts, joined by "; "); True if it was written."""
        if command.phase.value == self._phase and not events:
            return False
        text = "; ".join(events)
        self.bag.write("/palletrack/phase", t, self.m.phase(t, command.phase.value, command.halt_reason, text))
        self._phase = command.phase.value
        return True

    def write_call(self, t: float, call: TrackerCall) -> None:
        """``/palletrack/estimate`` of one tracker call; a valid estimate becomes the newest
        (:meth:`pose_transforms`) and, with the call's points, gives ``/palletrack/pallet_points``."""
        m = self.m
        self.bag.write("/palletrack/estimate", t,
                       m.tracker_call(call.stamp, call.kind, call.state, call.prior_T_o_pallet, call.estimate, call.start_error))
        est = call.estimate
        if est is not None and est.valid:
            self._est_tf = (call.stamp, est.T_o_pallet)
            if call.points_C is not None:
                self.bag.write("/palletrack/pallet_points", t, m.points(call.stamp, self._cropped(call)))

    def pose_transforms(self, t: float) -> list:
        """The ``/tf`` transforms of what the truck side knows: o -> fork and o -> camera from
        the newest state (stamped ``t``), o -> pallet_estimate from the newest valid estimate
        (stamped as its frame); empty before either."""
        m, out = self.m, []
        if self._state is not None:
            out.append(m.transform(t, "o", "fork", self.kin.T_o_fork(self._state)))
            out.append(m.transform(t, "o", "camera", self.kin.T_o_rgbd(self._state)))
        if self._est_tf is not None:
            out.append(m.transform(self._est_tf[0], "o", "pallet_estimate", self._est_tf[1]))
        return out

    def _cropped(self, call: TrackerCall) -> np.ndarray:
        """The frame's points in the tracking box at the estimated pose (what ICP matched)."""
        from ..kinematics import se3
        from ..tracking.sampling import crop

        tracker = self._calls.tracker
        kin = getattr(tracker, "kinematics", self.kin)  # several sensors: the reference sensor's
        T_C_P = se3.invert(kin.T_o_rgbd(call.state)) @ call.estimate.T_o_pallet
        pts = crop(call.points_C, tracker.track_box_C(T_C_P), tracker.camera)
        if pts.shape[0] > self.max_points:
            pts = pts[:: int(math.ceil(pts.shape[0] / self.max_points))]
        return pts

    def _transforms(self, obs) -> list:
        m, t, g = self.m, obs.t, obs.truth
        return [m.transform(t, "o", "fork_true", g.T_o_fork), m.transform(t, "o", "pallet_true", g.T_o_pallet),
                *self.pose_transforms(t)]


def sensor_bag_topics(cfg) -> dict[str, tuple[list[tuple[str, str]], object]]:
    """With ``sensors:``, each sensor but a first depth camera (whose frames are ``/camera/depth/*``):
    its topics and their types, and its intrinsics (None: a LiDAR, its sweeps a PointCloud2
    ``/<name>/points``); a depth camera's ``image_raw`` and ``image_float`` and ``camera_info``
    beside its link topic (:func:`~palletrack.config.sensors.sensor_topics`)."""
    if not cfg.sensors:
        return {}
    from ..config.sensors import sensor_topics
    from ..kinematics import make_sensors

    topics = sensor_topics(cfg)
    out = {}
    for k, s in enumerate(make_sensors(cfg)):
        if k == 0 and s.camera is not None:
            continue  # the reference camera: /camera/depth/*
        if s.camera is None:
            out[s.name] = ([(f"/{s.name}/points", "sensor_msgs/msg/PointCloud2")], None)
            continue
        image, info = topics[s.name]
        head = image.rpartition("/")[0]
        out[s.name] = ([(image, "sensor_msgs/msg/Image"), (f"{head}/image_float", "sensor_msgs/msg/Image"),
                        (info, "sensor_msgs/msg/CameraInfo")], s.camera)
    return out


class BagRecorders:
    """The bags of a command's runs: ``path`` itself for a single run, else one directory
    per run under ``path`` (``<scenario>_<controller>``). :meth:`close` closes whatever a
    failed run left open."""

    def __init__(self, path: Path | str, single: bool):
        self.path = Path(path)
        self.single = single
        if single and self.path.exists():
            raise FileExistsError(f"{self.path} exists: a bag is written to a new directory")
        self.open: list[BagRecorder] = []

    def for_run(self, scenario: str):
        def make(controller) -> BagRecorder:
            path = self.path if self.single else self.path / f"{scenario}_{controller.name}"
            if not self.single:
                self.path.mkdir(parents=True, exist_ok=True)
            rec = BagRecorder(path, controller)
            self.open.append(rec)
            return rec

        return make

    def close(self) -> None:
        for rec in self.open:
            rec.close()
