"""Replay: the tracker re-run on a recorded bag's frames, compared with what it gave then.

A bag from ``--record`` holds every call the tracker received (``/palletrack/estimate``:
start or update, the fork state at the frame's stamp, the withdrawal prior) and the frames
(``/camera/depth/image_float``, exact; ``image_raw`` 16UC1 otherwise). :func:`replay_bag`
makes the same calls, in the same order, on a tracker built from the recorded effective
config (or ``--config``) with ``--set`` on top, and compares: with identical settings every
estimate is identical (tested), with other settings the table says what they would have
done on this run, against the truth where the bag has it (``/sim/truth``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .messages import Messages, image_to_array, make_typestore, stamp_ns

__all__ = ["ReplayError", "RecordedBag", "ReplayRow", "ReplayReport", "replay_bag", "replay_command"]


class ReplayError(Exception):
    """A source that cannot be replayed (one line: what is wrong, what was found)."""


def _bag_dir(path: Path) -> Path:
    path = Path(path)
    if path.is_file() and path.suffix == ".mcap":
        path = path.parent
    if not (path / "metadata.yaml").is_file():
        raise ReplayError(f"{path}: not a ROS 2 bag directory (no metadata.yaml)")
    return path


class RecordedBag:
    """The messages of a bag, by topic, deserialized: ``topics[name] -> [(log_ns, msg)]``."""

    def __init__(self, path: Path | str, wanted: set[str] | None = None):
        from rosbags.rosbag2 import Reader
        from rosbags.rosbag2.errors import ReaderError

        self.path = _bag_dir(Path(path))
        self.ts = make_typestore()
        self.topics: dict[str, list] = {}
        try:
            with Reader(self.path) as reader:
                self.present = {c.topic: c.msgtype for c in reader.connections}
                conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
                for conn, t_ns, raw in reader.messages(connections=conns):
                    msg = self.ts.deserialize_cdr(raw, conn.msgtype)
                    self.topics.setdefault(conn.topic, []).append((t_ns, msg))
        except ReaderError as exc:
            raise ReplayError(f"{self.path}: cannot read the bag: {exc}") from exc

    def need(self, topic: str) -> list:
        if topic not in self.topics:
            listed = ", ".join(sorted(self.present)) or "none"
            raise ReplayError(f"{self.path}: no messages on {topic} (topics present: {listed})")
        return self.topics[topic]


@dataclass
class ReplayRow:
    """One update: the recorded and the replayed estimate, the truth at the frame."""

    stamp: float
    recorded_valid: bool
    replayed_valid: bool
    recorded_relative_tilt: float
    replayed_relative_tilt: float
    recorded_height_offset: float
    replayed_height_offset: float
    true_relative_tilt: float
    replayed_reason: str | None


@dataclass
class ReplayReport:
    source: str
    overrides: list[str]
    starts: int
    rows: list[ReplayRow] = field(default_factory=list)

    def _err(self, which: str) -> float | None:
        e = [getattr(r, f"{which}_relative_tilt") - r.true_relative_tilt for r in self.rows
             if getattr(r, f"{which}_valid") and math.isfinite(r.true_relative_tilt)]
        return math.degrees(math.sqrt(np.mean(np.square(e)))) if e else None

    def summary(self) -> dict:
        both = [r for r in self.rows if r.recorded_valid and r.replayed_valid]
        d_tilt = [abs(r.replayed_relative_tilt - r.recorded_relative_tilt) for r in both]
        d_h = [abs(r.replayed_height_offset - r.recorded_height_offset) for r in both]
        return {
            "source": self.source,
            "overrides": self.overrides,
            "starts": self.starts,
            "updates": len(self.rows),
            "valid_recorded": sum(r.recorded_valid for r in self.rows),
            "valid_replayed": sum(r.replayed_valid for r in self.rows),
            "validity_differs": sum(r.recorded_valid != r.replayed_valid for r in self.rows),
            "identical": all(r.recorded_valid == r.replayed_valid for r in self.rows)
            and all(a == 0.0 for a in d_tilt + d_h),
            "max_abs_diff_relative_tilt_deg": math.degrees(max(d_tilt)) if d_tilt else None,
            "max_abs_diff_height_offset_m": max(d_h) if d_h else None,
            "error_rms_recorded_deg": self._err("recorded"),
            "error_rms_replayed_deg": self._err("replayed"),
        }

    def table(self) -> str:
        s = self.summary()
        fmt = lambda v, p=4: "—" if v is None else f"{v:.{p}f}"  # noqa: E731
        lines = [
            f"replay of {s['source']}" + (f" with {' '.join(s['overrides'])}" if s["overrides"] else ""),
            f"{'':<12}{'valid':>8}{'err RMS°':>11}",
            f"{'recorded':<12}{s['valid_recorded']:>8}{fmt(s['error_rms_recorded_deg']):>11}",
            f"{'replayed':<12}{s['valid_replayed']:>8}{fmt(s['error_rms_replayed_deg']):>11}",
            f"{s['updates']} updates, validity differs on {s['validity_differs']}; largest difference "
            f"{fmt(s['max_abs_diff_relative_tilt_deg'], 6)} deg relative tilt, "
            f"{fmt(s['max_abs_diff_height_offset_m'], 6)} m height offset; identical: {s['identical']}",
        ]
        return "\n".join(lines)


def _state(msg):
    from ..kinematics import ForkState

    return ForkState(reach=msg.reach, fork_height=msg.fork_height, tilt=msg.tilt, limit_switch=bool(msg.limit_switch),
                     odometry=msg.odometry, stamp=Messages.seconds(msg.header), truck_stamp=msg.truck_stamp)


def _frames(bag: RecordedBag) -> tuple[dict[int, object], str]:
    for topic in ("/camera/depth/image_float", "/camera/depth/image_raw"):
        if topic in bag.topics:
            frames = {}
            for _, m in bag.topics[topic]:
                frames[stamp_ns(Messages.seconds(m.header))] = m
            return frames, topic
    bag.need("/camera/depth/image_raw")  # raises, listing what is there
    raise AssertionError


def _points(msg, rays32: np.ndarray) -> np.ndarray:
    """A depth image to the organized float32 cloud the simulator's camera makes."""
    z = image_to_array(msg)
    if z.dtype == np.uint16:
        z = np.where(z > 0, z.astype(np.float32) * np.float32(0.001), np.float32(np.nan))
    if z.shape != rays32.shape[:2]:
        raise ReplayError(f"depth image is {z.shape[1]}x{z.shape[0]}, the config's camera "
                          f"{rays32.shape[1]}x{rays32.shape[0]}")
    return rays32 * z[..., None]


def replay_bag(path: Path | str, cfg=None, overrides: list[str] = (), workdir: Path | None = None) -> ReplayReport:
    """Re-run the tracker of a ``--record`` bag; ``cfg``: a Config (default: the recorded one)."""
    from ..config import load_config
    from ..kinematics import make_camera
    from ..tracking import make_tracker

    topics = {"/palletrack/estimate", "/palletrack/config", "/camera/depth/image_float", "/camera/depth/image_raw",
              "/sim/truth"}
    bag = RecordedBag(path, topics)
    calls = bag.need("/palletrack/estimate")
    if cfg is None:
        text = bag.need("/palletrack/config")[0][1].data
        workdir = Path(workdir) if workdir is not None else bag.path
        workdir.mkdir(parents=True, exist_ok=True)
        recorded = workdir / "recorded.config.yaml"
        recorded.write_text(text)
        cfg = load_config(recorded, list(overrides))
    tracker = make_tracker(cfg)
    rays32 = make_camera(cfg).pixel_rays.astype(np.float32)
    frames, _ = _frames(bag)
    truth = {stamp_ns(Messages.seconds(m.header)): m.relative_tilt for _, m in bag.topics.get("/sim/truth", [])}
    report = ReplayReport(str(bag.path), list(overrides), 0)
    started = False
    for _, c in calls:
        key = stamp_ns(Messages.seconds(c.header))
        if key not in frames:
            raise ReplayError(f"{bag.path}: no depth frame at the tracker call's stamp {key * 1e-9:.3f} s")
        points = _points(frames[key], rays32)
        state = _state(c.state)
        if c.call == "start":
            report.starts += 1
            try:
                tracker.start(points, state)
                started = True
            except ValueError:
                started = False
            continue
        if not started:
            continue
        prior = np.asarray(c.prior_t_o_pallet, dtype=np.float64).reshape(4, 4) if c.has_prior else None
        est = tracker.update(points, state, prior_T_o_pallet=prior)
        report.rows.append(ReplayRow(
            stamp=key * 1e-9, recorded_valid=bool(c.valid), replayed_valid=bool(est.valid),
            recorded_relative_tilt=float(c.relative_tilt), replayed_relative_tilt=float(est.relative_tilt),
            recorded_height_offset=float(c.height_offset), replayed_height_offset=float(est.height_offset),
            true_relative_tilt=float(truth.get(key, math.nan)), replayed_reason=est.reason,
        ))
    return report


def replay_command(args) -> int:
    """``palletrack replay SOURCE``: a bag (from ``--record``) or an Azure Kinect ``.mkv``."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if Path(args.source).suffix.lower() == ".mkv":
        from .kinect import replay_mkv

        return replay_mkv(args.source, out, args)
    cfg = None
    if args.config is not None:
        from ..config import load_config

        cfg = load_config(args.config, args.overrides)
    report = replay_bag(args.source, cfg, args.overrides, workdir=out)
    rows = [r.__dict__ for r in report.rows]
    (out / "replay.json").write_text(json.dumps({"summary": report.summary(), "estimates": rows}, indent=2) + "\n")
    print(report.table())
    print(f"wrote {out / 'replay.json'}")
    return 0
