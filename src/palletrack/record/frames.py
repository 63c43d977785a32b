"""``palletrack frames SOURCE [--ply OUT]``: what a source's frames hold, and one as a PLY.

For a bag (any: ``--topics`` names a foreign one's) or an Azure Kinect ``.mkv``, one line a
frame: index, stamp, size, valid share, depth range and median. ``--ply OUT`` writes frame
``--frame N`` unprojected (the bag's camera info, checked against the config's camera as a
replay does; the ``.mkv``'s factory calibration) as a binary PLY of its valid points in the
camera's optical frame (x right, y down, z forward, metres), for a look in any point viewer.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .source import RecordedBag, ReplayError, TopicMap, depth_m, stamp_s

__all__ = ["FrameInfo", "frame_info", "write_ply", "frames_command"]


@dataclass(frozen=True)
class FrameInfo:
    index: int
    stamp: float
    width: int
    height: int
    valid_share: float
    depth_min_m: float | None
    depth_max_m: float | None
    depth_median_m: float | None

    def line(self) -> str:
        if self.depth_min_m is None:
            rng = "no valid pixel"
        else:
            rng = f"depth {self.depth_min_m:.3f}-{self.depth_max_m:.3f} m (median {self.depth_median_m:.3f})"
        return f"{self.index:>5} {self.stamp:>10.3f} s  {self.width}x{self.height}  valid {100 * self.valid_share:5.1f} %  {rng}"


def frame_info(index: int, stamp: float, z_m: np.ndarray) -> FrameInfo:
    """``z_m``: (H, W) planar depth in metres, NaN (or <= 0) invalid."""
    ok = np.isfinite(z_m) & (z_m > 0)
    v = z_m[ok]
    h, w = z_m.shape
    stats = (float(v.min()), float(v.max()), float(np.median(v))) if v.size else (None, None, None)
    return FrameInfo(index, stamp, w, h, float(ok.mean()), *stats)


def write_ply(path: Path | str, points: np.ndarray) -> int:
    """The finite rows of (..., 3) ``points`` as a binary little-endian float32 xyz PLY; returns their count."""
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    p = np.ascontiguousarray(p[np.isfinite(p).all(axis=1)], dtype="<f4")
    header = ("ply\nformat binary_little_endian 1.0\ncomment palletrack frames: camera optical frame, metres\n"
              f"element vertex {p.shape[0]}\nproperty float x\nproperty float y\nproperty float z\nend_header\n")
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(p.tobytes())
    return int(p.shape[0])


def _mkv(source: Path, want: int | None):
    from .kinect import KinectError, read_mkv

    try:
        camera, frames = read_mkv(source)
    except KinectError as exc:
        raise ReplayError(str(exc)) from exc
    infos = [frame_info(f.index, f.stamp, np.where(f.depth_mm > 0, f.depth_mm * 1e-3, np.nan)) for f in frames]
    cloud = None
    if want is not None:
        cloud = frames[_pick(want, len(frames))].points(camera.ray_table())
    return infos, cloud


def _bag(source: Path, topics: TopicMap, want: int | None, cfg):
    bag = RecordedBag(source, {topics.info}, topics)
    frames = bag.frames(topics)
    depths = [depth_m(img) for _, img in frames]
    infos = [frame_info(i, stamp_s(img), z) for i, ((_, img), z) in enumerate(zip(frames, depths))]
    cloud = None
    if want is not None:
        cloud = bag.unprojector(topics, cfg).cloud(depths[_pick(want, len(frames))])
    return infos, cloud


def _pick(i: int, n: int) -> int:
    if not -n <= i < n:
        raise ReplayError(f"--frame {i}: the source has {n} frame(s)")
    return i % n


def frames_command(args) -> int:
    from ..config import load_config

    source = Path(args.source)
    want = args.frame if args.ply is not None else None
    if source.suffix.lower() == ".mkv":
        infos, cloud = _mkv(source, want)
    else:
        infos, cloud = _bag(source, TopicMap.parse(args.topics), want, load_config(args.config, args.overrides))
    print(f"{source}: {len(infos)} frame(s)")
    print(f"{'frame':>5} {'stamp':>12}")
    for f in infos:
        print(f.line())
    if cloud is not None:
        n = write_ply(args.ply, cloud)
        print(f"wrote frame {_pick(want, len(infos))} as {n} points to {args.ply}")
    return 0
