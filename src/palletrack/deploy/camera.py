"""Live depth cameras for the on-truck process: frames in the optical frame C, stamped.

Sources (``palletrack run --camera SOURCE``):

- ``zenoh[:KEY]`` -- CDR ``sensor_msgs/Image`` depth (16UC1 mm or 32FC1 m) with
  ``sensor_msgs/CameraInfo`` over eclipse-zenoh (:mod:`.ros_msgs`; what ``truck-sim``
  publishes). ``KEY``: the image topic (default ``link.image_topic``); the camera info is
  the topic beside it named ``camera_info`` (default ``link.info_topic``);
- ``azure-kinect`` -- a live Azure Kinect (or a K4A-compatible Orbbec) through ``pyk4a``
  (optional: the ``[azure-kinect]`` extra, after Microsoft's SDK), NFOV unbinned depth, intrinsics and distortion from the
  device calibration.

Every source unprojects depth with **its own** intrinsics (and distortion, where it has
one) and refuses to start when they do not match the config's camera (``camera.*``),
naming both: the tracker crops with the config's model.

Stamps. A frame's ``stamp`` must be on the controller's monotonic clock. The capture time
in a message header is on the sender's clock, which is not this one without clock sync, so
by default a frame is stamped **when it is received** (``stamp="receive"``): the camera's
exposure-to-receipt latency then shows up as a stamp error. ``stamp="truck"`` trusts the
header to be on the *truck's* clock (``truck-sim`` stamps it so) and translates it with
the offset estimated from the truck's own states (:class:`ClockOffset`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from ..config.sensors import info_topic_beside
from ..kinematics import CameraIntrinsics, distortion
from ..tracking import Frame
from .errors import SetupError
from .ros_msgs import CAMERA_INFO_TYPE, IMAGE_TYPE, CameraInfo, CdrError, decode_camera_info, decode_image, image_depth_m, topic_key

__all__ = [
    "CameraMismatch",
    "ClockOffset",
    "DepthSource",
    "Unprojector",
    "ZenohDepthSource",
    "AzureKinectSource",
    "check_intrinsics",
    "info_topic_beside",
    "parse_camera_spec",
]

_F_TOL = 0.005  # relative tolerance on fx, fy
_C_TOL_PX = 1.0  # on cx, cy


class CameraMismatch(ValueError):
    """The source's camera is not the one the config describes."""


class DepthSource(Protocol):
    """A live depth camera. ``latest()``: the newest frame since the last call, or None."""

    name: str
    intrinsics: CameraIntrinsics | None

    def latest(self) -> Frame | None: ...

    def stats(self) -> dict[str, object]: ...

    def close(self) -> None: ...


def check_intrinsics(source_name: str, got: CameraIntrinsics, expected: CameraIntrinsics) -> None:
    """Raise :class:`CameraMismatch` naming both when the source's pinhole differs from the
    config's (size exactly; fx, fy within 0.5 %; cx, cy within 1 px)."""
    problems = []
    if (got.width, got.height) != (expected.width, expected.height):
        problems.append(f"size {got.width}x{got.height} vs {expected.width}x{expected.height} (camera.width_px/height_px)")
    for name in ("fx", "fy"):
        a, b = getattr(got, name), getattr(expected, name)
        if abs(a - b) > _F_TOL * b:
            problems.append(f"{name} {a:.2f} vs {b:.2f} px (camera.focal_px, or hfov_deg/vfov_deg)")
    for name in ("cx", "cy"):
        a, b = getattr(got, name), getattr(expected, name)
        if abs(a - b) > _C_TOL_PX:
            problems.append(f"{name} {a:.2f} vs {b:.2f} px (camera.principal_point_px)")
    if problems:
        raise CameraMismatch(
            f"camera {source_name} does not match the config's camera: " + "; ".join(problems)
            + " (source vs config)"
        )


class Unprojector:
    """Depth (H, W) in metres to an organized (H, W, 3) float32 cloud in C, from a pinhole
    and, optionally, OpenCV-style distortion (``plumb_bob``: k1 k2 p1 p2 k3;
    ``rational_polynomial``: k1 k2 p1 p2 k3 k4 k5 k6). The per-pixel ray table is built
    once (the distortion inverted by fixed-point iteration)."""

    def __init__(self, intrinsics: CameraIntrinsics, distortion_model: str = "", d: tuple[float, ...] = ()):
        self.intrinsics = intrinsics
        self.distortion_model = distortion_model
        self.d = tuple(float(x) for x in d)
        rays = np.array(intrinsics.pixel_rays)  # z = 1, ideal pinhole
        if any(self.d):
            rays[..., 0], rays[..., 1] = _undistort(rays[..., 0], rays[..., 1], distortion_model, self.d)
        self.rays = rays.astype(np.float32)

    def cloud(self, depth_m: np.ndarray) -> np.ndarray:
        h, w = self.rays.shape[:2]
        if depth_m.shape != (h, w):
            raise CdrError(f"depth image is {depth_m.shape[1]}x{depth_m.shape[0]}, the camera info says {w}x{h}")
        return self.rays * depth_m[..., None]


def _undistort(xd, yd, model: str, d: tuple[float, ...], iterations: int = 100):
    """The lens model inverted by OpenCV's fixed point (:func:`~palletrack.kinematics.distortion.undistort_fixed_point`)."""
    if model not in distortion.DISTORTION_MODELS:
        raise CameraMismatch(f"distortion model {model!r} not supported (plumb_bob or rational_polynomial)")
    return distortion.undistort_fixed_point(xd, yd, distortion.coefficients(model, d), iterations)


def intrinsics_from_info(info: CameraInfo, depth_range: tuple[float, float]) -> CameraIntrinsics:
    k = info.k
    if not (k[0] > 0 and k[4] > 0 and info.width > 0 and info.height > 0):
        raise CameraMismatch(f"camera info without a usable K ({info.width}x{info.height}, K={k})")
    return CameraIntrinsics(width=info.width, height=info.height, fx=k[0], fy=k[4], cx=k[2], cy=k[5],
                            min_depth=depth_range[0], max_depth=depth_range[1])


class ClockOffset:
    """The truck's clock relative to ours, from the states it sends: the smallest
    ``receive - sender`` time over the last ``window_s`` (the least delayed state bounds the
    offset best; what remains is the one-way delay of that state, a millisecond or so on a
    quiet link). ``to_local(truck_s)`` translates a truck-clock time; None until a state
    has arrived."""

    def __init__(self, window_s: float = 5.0):
        self.window_s = window_s
        self._samples: list[tuple[float, float]] = []  # (receive time, receive - sender)
        self._lock = threading.Lock()

    def add(self, sender_s: float, receive_s: float) -> None:
        with self._lock:
            self._samples.append((receive_s, receive_s - sender_s))
            cutoff = receive_s - self.window_s
            while self._samples and self._samples[0][0] < cutoff:
                self._samples.pop(0)

    @property
    def offset(self) -> float | None:
        with self._lock:
            return min(o for _, o in self._samples) if self._samples else None

    def to_local(self, truck_s: float) -> float | None:
        off = self.offset
        return None if off is None else truck_s + off


@dataclass
class _Counts:
    received: int = 0
    delivered: int = 0
    superseded: int = 0  # a newer frame arrived before the controller took this one
    before_info: int = 0  # images before any camera info
    unstamped: int = 0  # stamp="truck" before the clock offset was known
    errors: int = 0
    last_error: str | None = None


class ZenohDepthSource:
    """Depth frames from two zenoh subscribers (see the module doc). Decoding and
    unprojection run in zenoh's callback thread; ``latest()`` hands over the newest frame."""

    def __init__(
        self,
        session,
        image_topic: str,
        info_topic: str,
        domain_id: int,
        expected: CameraIntrinsics,
        clock: Callable[[], float],
        stamp: str = "receive",
        clock_offset: ClockOffset | None = None,
        sensor: str | None = None,
    ):
        if stamp not in ("receive", "truck"):
            raise ValueError(f"frame stamp {stamp!r}: expected 'receive' or 'truck'")
        if stamp == "truck" and clock_offset is None:
            raise ValueError("stamp='truck' needs the ClockOffset estimated from the truck's states")
        self.name = image_topic
        self.sensor = sensor or image_topic  # the frames' sensor name (several sensors: the config's)
        self.image_key = topic_key(domain_id, image_topic, IMAGE_TYPE)
        self.info_key = topic_key(domain_id, info_topic, CAMERA_INFO_TYPE)
        self.expected = expected
        self.clock = clock
        self.stamp_mode = stamp
        self.clock_offset = clock_offset
        self.intrinsics: CameraIntrinsics | None = None
        self.mismatch: CameraMismatch | None = None
        self._unproject: Unprojector | None = None
        self._info: tuple | None = None
        self._lock = threading.Lock()
        self._newest: Frame | None = None
        self._counts = _Counts()
        self._session = session
        self._subs = [
            session.declare_subscriber(self.info_key, self._on_info),
            session.declare_subscriber(self.image_key, self._on_image),
        ]

    # --- zenoh callbacks (zenoh's thread) --------------------------------------------------
    def _on_info(self, sample) -> None:
        try:
            info = decode_camera_info(sample.payload.to_bytes())
            key = (info.width, info.height, info.k, info.distortion_model, info.d)
            if key == self._info:
                return
            intr = intrinsics_from_info(info, (self.expected.min_depth, self.expected.max_depth))
            check_intrinsics(self.name, intr, self.expected)
            unproject = Unprojector(intr, info.distortion_model, info.d)
        except CameraMismatch as exc:
            with self._lock:
                self.mismatch = exc
            return
        except CdrError as exc:
            self._error(f"camera info: {exc}")
            return
        with self._lock:
            self._info, self.intrinsics, self._unproject, self.mismatch = key, intr, unproject, None

    def _on_image(self, sample) -> None:
        rx = self.clock()
        c = self._counts
        c.received += 1
        unproject = self._unproject
        if unproject is None:
            c.before_info += 1
            return
        try:
            img = decode_image(sample.payload.to_bytes())
            points_C = unproject.cloud(image_depth_m(img))
        except CdrError as exc:
            self._error(f"depth image: {exc}")
            return
        if self.stamp_mode == "receive":
            stamp = rx
        else:
            stamp = self.clock_offset.to_local(img.stamp.ns * 1e-9)
            if stamp is None:
                c.unstamped += 1
                return
        frame = Frame(points_C=points_C, stamp=stamp, sensor=self.sensor, seq=c.received)
        with self._lock:
            if self._newest is not None:
                c.superseded += 1
            self._newest = frame

    def _error(self, text: str) -> None:
        self._counts.errors += 1
        self._counts.last_error = text

    # --- the controller's side -------------------------------------------------------------
    def latest(self) -> Frame | None:
        with self._lock:
            if self.mismatch is not None:
                raise self.mismatch
            f, self._newest = self._newest, None
        if f is not None:
            self._counts.delivered += 1
        return f

    def stats(self) -> dict[str, object]:
        return dict(vars(self._counts))

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._subs = []


class AzureKinectSource:
    """A live Azure Kinect through ``pyk4a``: NFOV unbinned depth at ``fps`` (5, 15 or 30),
    unprojected with the device's factory calibration (its intrinsics and distortion,
    OpenCV's rational model). Frames are stamped on receipt (the device timestamp is on the
    camera's own clock)."""

    def __init__(self, expected: CameraIntrinsics, clock: Callable[[], float], fps: float = 30.0):
        try:
            import pyk4a
        except ImportError:
            raise SetupError("the azure-kinect camera needs pyk4a and the Azure Kinect SDK: install the SDK, then "
                             "pip install 'palletrack[azure-kinect]' (pyk4a)") from None
        rates = {5: pyk4a.FPS.FPS_5, 15: pyk4a.FPS.FPS_15, 30: pyk4a.FPS.FPS_30}
        if int(fps) not in rates:
            raise SetupError(f"Azure Kinect runs at 5, 15 or 30 fps, not {fps}")
        self._pyk4a = pyk4a
        self.name = "azure-kinect"
        self.clock = clock
        self._k4a = pyk4a.PyK4A(pyk4a.Config(depth_mode=pyk4a.DepthMode.NFOV_UNBINNED, camera_fps=rates[int(fps)],
                                             color_resolution=pyk4a.ColorResolution.OFF, synchronized_images_only=False))
        self._k4a.start()
        cal = self._k4a.calibration
        K = cal.get_camera_matrix(pyk4a.CalibrationType.DEPTH)
        dist = cal.get_distortion_coefficients(pyk4a.CalibrationType.DEPTH)  # k1 k2 p1 p2 k3 k4 k5 k6
        self.intrinsics = CameraIntrinsics(width=640, height=576, fx=float(K[0, 0]), fy=float(K[1, 1]),
                                           cx=float(K[0, 2]), cy=float(K[1, 2]),
                                           min_depth=expected.min_depth, max_depth=expected.max_depth)
        check_intrinsics(self.name, self.intrinsics, expected)
        self._unproject = Unprojector(self.intrinsics, "rational_polynomial", tuple(float(x) for x in dist[:8]))
        self._seq = 0

    def latest(self) -> Frame | None:
        try:
            cap = self._k4a.get_capture(timeout=0)
        except self._pyk4a.K4ATimeoutException:
            return None
        depth = cap.depth
        if depth is None:
            return None
        rx = self.clock()
        z = depth.astype(np.float32) * np.float32(0.001)
        z[depth == 0] = np.nan
        self._seq += 1
        return Frame(points_C=self._unproject.cloud(z), stamp=rx, sensor=self.name, seq=self._seq)

    def stats(self) -> dict[str, object]:
        return {"delivered": self._seq}

    def close(self) -> None:
        self._k4a.stop()


def parse_camera_spec(spec: str, default_topic: str) -> tuple[str, str | None]:
    """``"zenoh"`` / ``"zenoh:/a/b"`` / ``"azure-kinect"`` -> (kind, topic or None)."""
    kind, sep, rest = spec.partition(":")
    if kind == "zenoh":
        return "zenoh", (rest if sep and rest else default_topic)
    if kind == "azure-kinect" and not sep:
        return "azure-kinect", None
    raise SetupError(f"camera source {spec!r}: expected zenoh, zenoh:/TOPIC or azure-kinect")
