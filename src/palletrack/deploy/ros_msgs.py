"""ROS 2 depth-camera messages on the wire: CDR ``sensor_msgs/Image`` and ``CameraInfo``.

Written by hand from the message definitions (no ROS install needed): plain little-endian
CDR (XCDR1, the encoding ROS 2's middlewares use), a 4-byte encapsulation header
``00 01 00 00``, then the fields in order, each aligned to its own size (strings and
sequences: a u32 length first; strings include their terminating NUL), alignment counted
from the end of the encapsulation header. Big-endian CDR (``00 00``) is decoded too.

Key expressions follow ROS 2's rmw_zenoh: ``<domain>/<topic without its leading
/>/<DDS type name>/<type hash>``, e.g. ``0/camera/depth/image_raw/sensor_msgs::msg::dds_::
Image_/RIHS01_d31d...``. The two RIHS01 type hashes are those of the Humble/Jazzy message
definitions (checked against ``rosbags``' ``hash_rihs01`` in the tests). This was *not*
tested against a ROS 2 installation: rmw_zenoh also sends an attachment (sequence number,
source timestamp, publisher gid) and liveliness tokens for its graph; we send neither and
ignore both on receipt.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Stamp",
    "Image",
    "CameraInfo",
    "CdrError",
    "encode_image",
    "decode_image",
    "encode_camera_info",
    "decode_camera_info",
    "topic_key",
    "IMAGE_TYPE",
    "CAMERA_INFO_TYPE",
]

#: (DDS type name, RIHS01 type hash) as rmw_zenoh puts them into a topic's key expression
IMAGE_TYPE = ("sensor_msgs::msg::dds_::Image_", "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47")
CAMERA_INFO_TYPE = (
    "sensor_msgs::msg::dds_::CameraInfo_",
    "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275",
)

_CDR_LE = b"\x00\x01\x00\x00"
_CDR_BE = b"\x00\x00\x00\x00"


class CdrError(ValueError):
    """Bytes that are not the expected message."""


def topic_key(domain_id: int, topic: str, msg_type: tuple[str, str]) -> str:
    """rmw_zenoh's key expression of ``topic`` (a fully qualified ROS name, ``/a/b``)."""
    if domain_id < 0:
        raise ValueError(f"ROS domain id must be >= 0, got {domain_id}")
    name = topic.strip("/")
    if not name or "//" in name or any(c in name for c in "*$?#"):
        raise ValueError(f"topic {topic!r} is not a ROS topic name like /camera/depth/image_raw")
    return f"{domain_id}/{name}/{msg_type[0]}/{msg_type[1]}"


@dataclass(frozen=True)
class Stamp:
    """``builtin_interfaces/Time``: seconds and nanoseconds (int32, uint32)."""

    sec: int
    nanosec: int

    @classmethod
    def from_ns(cls, ns: int) -> "Stamp":
        return cls(int(ns // 1_000_000_000), int(ns % 1_000_000_000))

    @property
    def ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nanosec


@dataclass(frozen=True)
class Image:
    """``sensor_msgs/Image``; ``data`` is the raw row-major buffer (``step`` bytes a row)."""

    stamp: Stamp
    frame_id: str
    height: int
    width: int
    encoding: str
    is_bigendian: bool
    step: int
    data: bytes | memoryview


@dataclass(frozen=True)
class CameraInfo:
    """``sensor_msgs/CameraInfo`` (the fields a depth source needs, and the rest)."""

    stamp: Stamp
    frame_id: str
    height: int
    width: int
    distortion_model: str
    d: tuple[float, ...]
    k: tuple[float, ...]  # 3x3 row-major: fx 0 cx / 0 fy cy / 0 0 1
    r: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    p: tuple[float, ...] = field(default=())  # 3x4; empty: built from k
    binning_x: int = 0
    binning_y: int = 0
    roi: tuple[int, int, int, int, bool] = (0, 0, 0, 0, False)  # x_offset, y_offset, height, width, do_rectify

    def __post_init__(self) -> None:
        if len(self.k) != 9 or len(self.r) != 9:
            raise ValueError("CameraInfo k and r must have 9 elements")
        if not self.p:
            k = self.k
            object.__setattr__(self, "p", (k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0))
        if len(self.p) != 12:
            raise ValueError("CameraInfo p must have 12 elements")


def _alignment(fmt: str) -> int:
    """CDR aligns each primitive to its size; a struct format's first type decides."""
    return struct.calcsize("<" + fmt.lstrip("0123456789")[0])


class _Writer:
    def __init__(self):
        self.parts: list[bytes] = [_CDR_LE]
        self.pos = 0  # offset after the encapsulation header

    def _align(self, n: int) -> None:
        pad = -self.pos % n
        if pad:
            self.parts.append(b"\x00" * pad)
            self.pos += pad

    def put(self, fmt: str, *values) -> None:
        self._align(_alignment(fmt))
        b = struct.pack("<" + fmt, *values)
        self.parts.append(b)
        self.pos += len(b)

    def string(self, s: str) -> None:
        b = s.encode() + b"\x00"
        self.put("I", len(b))
        self.parts.append(b)
        self.pos += len(b)

    def octets(self, b: bytes | memoryview) -> None:
        self.put("I", len(b))
        self.parts.append(bytes(b))
        self.pos += len(b)

    def doubles(self, values, with_length: bool) -> None:
        if with_length:
            self.put("I", len(values))
        if values:
            self.put(f"{len(values)}d", *values)

    def header(self, stamp: Stamp, frame_id: str) -> None:
        self.put("iI", stamp.sec, stamp.nanosec)
        self.string(frame_id)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


class _Reader:
    def __init__(self, data: bytes | memoryview):
        mv = memoryview(data).cast("B")
        if len(mv) < 4:
            raise CdrError(f"{len(mv)} bytes: shorter than the CDR encapsulation header")
        head = bytes(mv[:4])
        if head == _CDR_LE:
            self.e = "<"
        elif head == _CDR_BE:
            self.e = ">"
        else:
            raise CdrError(f"unknown CDR encapsulation {head.hex()} (expected plain CDR, 0001 or 0000)")
        self.buf = mv[4:]
        self.pos = 0

    def get(self, fmt: str):
        self.pos += -self.pos % _alignment(fmt)
        n = struct.calcsize("<" + fmt)
        if self.pos + n > len(self.buf):
            raise CdrError(f"message ends at byte {len(self.buf)}, needed {self.pos + n}")
        values = struct.unpack_from(self.e + fmt, self.buf, self.pos)
        self.pos += n
        return values

    def octets(self) -> memoryview:
        (n,) = self.get("I")
        if self.pos + n > len(self.buf):
            raise CdrError(f"a sequence of {n} bytes overruns the message ({len(self.buf) - self.pos} left)")
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out

    def string(self) -> str:
        b = self.octets()
        if len(b) == 0 or b[-1] != 0:
            raise CdrError("string without its terminating NUL")
        try:
            return bytes(b[:-1]).decode()
        except UnicodeDecodeError as exc:
            raise CdrError(f"string not UTF-8: {exc}") from None

    def doubles(self, n: int | None = None) -> tuple[float, ...]:
        if n is None:
            (n,) = self.get("I")
            if n > len(self.buf):
                raise CdrError(f"sequence of {n} doubles overruns the message")
        return self.get(f"{n}d") if n else ()

    def header(self) -> tuple[Stamp, str]:
        sec, nanosec = self.get("iI")
        return Stamp(sec, nanosec), self.string()


def encode_image(msg: Image) -> bytes:
    w = _Writer()
    w.header(msg.stamp, msg.frame_id)
    w.put("II", msg.height, msg.width)
    w.string(msg.encoding)
    w.put("B", int(msg.is_bigendian))
    w.put("I", msg.step)
    w.octets(msg.data)
    return w.bytes()


def decode_image(data: bytes | memoryview) -> Image:
    """The message; ``data`` is a view into ``data`` (no copy)."""
    r = _Reader(data)
    stamp, frame_id = r.header()
    height, width = r.get("II")
    encoding = r.string()
    (big,) = r.get("B")
    (step,) = r.get("I")
    pixels = r.octets()
    if len(pixels) != step * height:
        raise CdrError(f"image data is {len(pixels)} bytes, expected step {step} x height {height}")
    return Image(stamp, frame_id, height, width, encoding, bool(big), step, pixels)


def encode_camera_info(msg: CameraInfo) -> bytes:
    w = _Writer()
    w.header(msg.stamp, msg.frame_id)
    w.put("II", msg.height, msg.width)
    w.string(msg.distortion_model)
    w.doubles(msg.d, with_length=True)
    w.doubles(msg.k, with_length=False)
    w.doubles(msg.r, with_length=False)
    w.doubles(msg.p, with_length=False)
    w.put("II", msg.binning_x, msg.binning_y)
    x, y, h, wd, rect = msg.roi
    w.put("IIII", x, y, h, wd)
    w.put("B", int(rect))
    return w.bytes()


def decode_camera_info(data: bytes | memoryview) -> CameraInfo:
    r = _Reader(data)
    stamp, frame_id = r.header()
    height, width = r.get("II")
    model = r.string()
    d = r.doubles()
    k, rr, p = r.doubles(9), r.doubles(9), r.doubles(12)
    bx, by = r.get("II")
    x, y, h, wd = r.get("IIII")
    (rect,) = r.get("B")
    return CameraInfo(stamp, frame_id, height, width, model, d, k, rr, p, bx, by, (x, y, h, wd, bool(rect)))


def depth_image(stamp: Stamp, frame_id: str, depth_m: np.ndarray, encoding: str = "16UC1") -> Image:
    """An Image of planar depth ``depth_m`` (H, W) in metres, NaN/inf/<= 0 where invalid:
    ``16UC1`` millimetres (0 = invalid, values above 65.535 m invalid too) or ``32FC1``
    metres (NaN = invalid), little-endian."""
    depth_m = np.asarray(depth_m)
    if depth_m.ndim != 2:
        raise ValueError(f"depth image must be (H, W), got shape {depth_m.shape}")
    h, w = depth_m.shape
    valid = np.isfinite(depth_m) & (depth_m > 0)
    if encoding == "16UC1":
        mm = np.where(valid, np.rint(np.where(valid, depth_m, 0.0) * 1000.0), 0.0)
        mm[mm > 65535] = 0
        buf = mm.astype("<u2")
        step = 2 * w
    elif encoding == "32FC1":
        buf = np.where(valid, depth_m, np.nan).astype("<f4")
        step = 4 * w
    else:
        raise ValueError(f"depth encoding {encoding!r}: expected 16UC1 or 32FC1")
    return Image(stamp, frame_id, h, w, encoding, False, step, buf.tobytes())


def image_depth_m(img: Image) -> np.ndarray:
    """(H, W) float32 planar depth in metres, NaN where invalid, from a 16UC1 (mm, 0 =
    invalid) or 32FC1 (m, NaN or <= 0 invalid) image; ``CdrError`` for anything else."""
    kinds = {"16UC1": ("u2", 2), "mono16": ("u2", 2), "32FC1": ("f4", 4)}
    if img.encoding not in kinds:
        raise CdrError(f"depth image encoding {img.encoding!r}: expected 16UC1 (mm) or 32FC1 (m)")
    kind, size = kinds[img.encoding]
    if img.step < size * img.width:
        raise CdrError(f"image step {img.step} shorter than width {img.width} x {size} bytes")
    dt = np.dtype(kind).newbyteorder(">" if img.is_bigendian else "<")
    rows = np.frombuffer(img.data, dtype=np.uint8).reshape(img.height, img.step)
    px = rows[:, : size * img.width].copy().view(dt).reshape(img.height, img.width)
    if kind == "u2":
        z = px.astype(np.float32) * np.float32(0.001)
        z[px == 0] = np.nan
    else:
        z = px.astype(np.float32)
        z[~(z > 0)] = np.nan
    return z
