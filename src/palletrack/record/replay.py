"""Replay: the tracker re-run on a bag's frames, compared with what it gave then and the truth.

Two modes (:func:`replay_bag`):

- **recorded calls** (a ``--record`` bag, the default): the bag holds every call the tracker
  received (``/palletrack/estimate``: start or update, the fork state the controller handed
  it, i.e. the state interpolated at the frame's stamp, and the withdrawal prior). The same
  calls, in the same order, on a tracker built from the recorded effective config (or
  ``--config``) with ``--set`` on top: with identical settings every estimate is identical
  (bit for bit, tested); with others the table says what they would have done on this run.
- **frames** (a bag without recorded calls, e.g. another system's, or ``fresh=True``): every depth frame in
  turn, the fork state at the frame's stamp interpolated by
  :class:`~palletrack.control.history.StateHistory` (the controller's) from the states
  logged up to the frame's arrival; the tracker starts on the first frame it can and updates
  on every later one. No phase is known, so the prior follows the limit switch: while it
  reads on (the load on the heel) none (the pallet moves with the fork); once off, the
  pallet rests on the surface, fixed in the world, and its last valid estimate, moved by the
  odometry since, is the prior (the withdrawal's prediction).

Frames are unprojected with the bag's camera info (:meth:`.source.RecordedBag.unprojector`).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from .messages import stamp_ns
from .report import ReplayReport, ReplayRow
from .source import JointMap, RecordedBag, ReplayError, TopicMap, depth_m, stamp_s

__all__ = ["ReplayError", "RecordedBag", "ReplayRow", "ReplayReport", "replay_bag", "replay_command"]

_ESTIMATE, _CONFIG, _TRUTH = "/palletrack/estimate", "/palletrack/config", "/sim/truth"


def _config(bag: RecordedBag, cfg, overrides, workdir: Path | None):
    """``cfg``, else the bag's recorded effective config (else the defaults) with ``overrides``."""
    from ..config import load_config

    if cfg is not None:
        return cfg
    if _CONFIG not in bag.topics:
        return load_config(None, list(overrides))
    workdir = Path(workdir) if workdir is not None else bag.path
    workdir.mkdir(parents=True, exist_ok=True)
    recorded = workdir / "recorded.config.yaml"
    recorded.write_text(bag.topics[_CONFIG][0][1].data)
    return load_config(recorded, list(overrides))


def replay_bag(path: Path | str, cfg=None, overrides: list[str] = (), workdir: Path | None = None,
               topics: TopicMap | None = None, joints: JointMap | None = None, fresh: bool = False) -> ReplayReport:
    """Re-run the tracker on a bag; ``cfg``: a Config (default: the recorded one, else the
    defaults); ``topics``/``joints``: the names of a foreign bag (see :mod:`.source`)."""
    from ..tracking import make_tracker

    topics = topics or TopicMap()
    bag = RecordedBag(path, {_ESTIMATE, _CONFIG, _TRUTH, topics.info, topics.state}, topics)
    frames = bag.frames(topics)
    cfg = _config(bag, cfg, overrides, workdir)
    if cfg.sensors:
        names = ", ".join(x.name for x in cfg.sensors)
        if not fresh:
            raise ReplayError(f"{bag.path}: recorded with several sensors ({names}; sensors:), whose calls the bag "
                              "does not hold exactly (which frames went in): --fresh re-tracks the frames as they "
                              "were bundled, or --fresh --set 'sensors=[]' the reference camera's (/camera/depth/*) alone")
        report = ReplayReport(str(bag.path), list(overrides), 0, f"frames of {names}")
        truth = {stamp_ns(stamp_s(m)): m for _, m in bag.topics.get(_TRUTH, [])}
        _replay_sensors(path, cfg, topics, joints, truth, report)
        return report
    unproject = bag.unprojector(topics, cfg)
    truth = {stamp_ns(stamp_s(m)): m for _, m in bag.topics.get(_TRUTH, [])}
    recorded_calls = not fresh and _ESTIMATE in bag.topics
    report = ReplayReport(str(bag.path), list(overrides), 0, "recorded calls" if recorded_calls else "frames")
    tracker = make_tracker(cfg)
    if recorded_calls:
        _replay_calls(bag, frames, unproject, tracker, truth, report)
    else:
        _replay_frames(bag, frames, bag.states(topics, joints), unproject, tracker, truth, report,
                       cfg.controller.state_history_s, cfg.controller.state_smoothing_s, cfg.controller.start_settle_s)
    return report


def _row(stamp_key: int, est, state, truth: dict, recorded=None) -> ReplayRow:
    g = truth.get(stamp_key)
    row = ReplayRow(stamp=stamp_key * 1e-9, replayed_valid=bool(est.valid), replayed_relative_tilt=float(est.relative_tilt),
                    replayed_height_offset=float(est.height_offset), replayed_reason=est.reason,
                    state_tilt=state.tilt, state_fork_height=state.fork_height, state_reach=state.reach)
    if g is not None:
        row.true_relative_tilt, row.true_height_offset = float(g.relative_tilt), float(g.height_offset)
    if recorded is not None:
        row.recorded_valid = bool(recorded.valid)
        row.recorded_relative_tilt, row.recorded_height_offset = float(recorded.relative_tilt), float(recorded.height_offset)
    return row


def _replay_calls(bag, frames, unproject, tracker, truth, report) -> None:
    from .source import truck_state

    by_stamp = {stamp_ns(stamp_s(m)): m for _, m in frames}
    started = False
    for _, c in bag.need(_ESTIMATE):
        key = stamp_ns(stamp_s(c))
        if key not in by_stamp:
            raise ReplayError(f"{bag.path}: no depth frame at the tracker call's stamp {key * 1e-9:.3f} s")
        points = unproject.cloud(depth_m(by_stamp[key]))
        state = truck_state(c.state)
        if c.call == "start":
            report.starts += 1
            try:
                tracker.start(points, state)
                started = True
            except ValueError as exc:
                report.start_errors.append(str(exc))
                started = False
            continue
        if not started:
            continue
        prior = np.asarray(c.prior_t_o_pallet, dtype=np.float64).reshape(4, 4) if c.has_prior else None
        est = tracker.update(points, state, prior_T_o_pallet=prior)
        report.rows.append(_row(key, est, state, truth, recorded=c))


def _replay_frames(bag, frames, states, unproject, tracker, truth, report, history_s: float, smoothing_s: float,
                   settle_s: float) -> None:
    from ..control.history import StateHistory

    history = StateHistory(history_s, smoothing_s=smoothing_s)
    prior = _Prior()
    recorded = {stamp_ns(stamp_s(c)): c for _, c in bag.topics.get(_ESTIMATE, []) if c.call == "update"}
    states = sorted(states, key=lambda ts: ts[0])
    i = 0
    for log_ns, img in frames:
        i = _arrived(history, states, i, log_ns)
        t = stamp_s(img)
        key = stamp_ns(t)
        state = history.at(t)
        if state is None:
            report.skipped.append(f"no truck state at the frame's time {t:.3f} s")
            continue
        if not tracker.started:
            if history.span < settle_s:
                continue  # the controller's start frame waits for settle_s of states (control.controller)
            state = history.settled(t, settle_s) if settle_s > 0 else state
        points = unproject.cloud(depth_m(img))
        if not tracker.started:
            report.starts += 1
            try:
                tracker.start(points, state)
            except ValueError as exc:
                report.start_errors.append(f"{t:.3f} s: {exc}")
            continue
        est = tracker.update(points, state, prior_T_o_pallet=prior(state))
        prior.seen(state, est)
        report.rows.append(_row(key, est, state, truth, recorded=recorded.get(key)))


def _arrived(history, states: list, i: int, log_ns: int) -> int:
    """The states logged by ``log_ns`` (what had arrived when a frame did), from ``states[i]``
    on, into ``history`` (newer ones only, as the controller's gate); the next index."""
    while i < len(states) and states[i][0] <= log_ns:
        s = states[i][1]
        if history.newest is None or s.stamp > history.newest.stamp:
            history.add(s)
        i += 1
    return i


class _Prior:
    """The prior the frames mode gives an update: none while the limit switch reads on (the
    pallet rides the fork); once off, the pallet rests, fixed in the world: its last valid
    estimate moved by the odometry since (as ``WithdrawalMonitor.prior``)."""

    def __init__(self):
        self.anchor = None  # (T_o_pallet, odometry) of the last valid estimate with the switch off

    def __call__(self, state):
        from ..kinematics import se3

        if state.limit_switch or self.anchor is None:
            return None
        T_o_pallet, odo = self.anchor
        return se3.translation(-(state.odometry - odo), 0.0, 0.0) @ T_o_pallet

    def seen(self, state, est) -> None:
        self.anchor = None if state.limit_switch else ((est.T_o_pallet, state.odometry) if est.valid else self.anchor)


def _replay_sensors(path, cfg, topics: TopicMap, joints, truth: dict, report) -> None:
    """The frames mode with several sensors: every sensor's frames from its topics
    (:func:`~palletrack.record.bag.sensor_bag_topics`), the frames written at one log time
    bundled as ``run`` bundled them (:class:`~palletrack.tracking.frame.FrameBundler`, each
    other sensor's newest riding along for 1.5 of its periods), each paired with the state
    at its own stamp, into the multi-sensor tracker of ``cfg``."""
    from ..control.history import StateHistory
    from ..kinematics import make_sensors
    from ..tracking import Frame, SensorFrame, make_multi_tracker
    from ..tracking.frame import FrameBundler
    from .bag import sensor_bag_topics

    sensors, extra = make_sensors(cfg), sensor_bag_topics(cfg)
    wanted = {topics.state, topics.info, _ESTIMATE, "/camera/depth/image_raw", "/camera/depth/image_float"}
    wanted |= {t for names, _ in extra.values() for t, _ in names}
    bag = RecordedBag(path, wanted)
    feeds = []  # (sensor order, name, [(log_ns, msg)], msg -> points)
    for k, s in enumerate(sensors):
        if s.name not in extra:  # the reference camera
            un = bag.unprojector_of(topics.info, s.camera)
            feeds.append((k, s.name, bag.frames(topics), lambda m, un=un: un.cloud(depth_m(m))))
        elif s.camera is None:
            ((topic, _),) = extra[s.name][0]
            feeds.append((k, s.name, bag.topics.get(topic, []), _xyz))
        else:
            (raw, _), (flt, _), (info, _) = extra[s.name][0]
            un = bag.unprojector_of(info, s.camera)
            feeds.append((k, s.name, bag.topics.get(flt) or bag.need(raw, f"the {s.name} camera's depth images"),
                          lambda m, un=un: un.cloud(depth_m(m))))
    arrivals = sorted((log_ns, k, name, msg, decode) for k, name, msgs, decode in feeds for log_ns, msg in msgs)
    states = sorted(bag.states(topics, joints), key=lambda ts: ts[0])
    history, prior = StateHistory(cfg.controller.state_history_s, smoothing_s=cfg.controller.state_smoothing_s), _Prior()
    bundler = FrameBundler({s.name: 1.0 / s.rate_hz for s in sensors}, hold=1.5)
    tracker = make_multi_tracker(cfg)
    recorded = {stamp_ns(stamp_s(c)): c for _, c in bag.topics.get(_ESTIMATE, []) if c.call == "update"}
    i = j = 0
    while j < len(arrivals):
        log_ns = arrivals[j][0]
        group = []
        while j < len(arrivals) and arrivals[j][0] == log_ns:  # what one tick wrote
            _, _, name, msg, decode = arrivals[j]
            group.append(Frame(decode(msg), stamp_s(msg), name))
            j += 1
        i = _arrived(history, states, i, log_ns)
        bundle = bundler.add(group)
        if bundle is None:
            continue
        frames = []
        for f in (bundle, *bundle.others):
            st = history.at(f.stamp)
            if st is None:
                report.skipped.append(f"no truck state at the {f.sensor} frame's time {f.stamp:.3f} s")
                continue
            frames.append(SensorFrame(f.sensor, f.points_C, st, f.stamp))
        if not frames:
            continue
        settle = cfg.controller.start_settle_s
        if not tracker.started and settle > 0:
            if history.span < settle:
                continue  # the controller's start frame waits for settle_s of states (control.controller)
            frames = [replace(f, state=history.settled(f.stamp, settle)) for f in frames]
        latest = max(frames, key=lambda f: f.stamp)
        if not tracker.started:
            report.starts += 1
            try:
                tracker.start_frames(frames)
            except ValueError as exc:
                report.start_errors.append(f"{latest.stamp:.3f} s: {exc}")
            continue
        est = tracker.update_frames(frames, prior_T_o_pallet=prior(latest.state))
        prior.seen(latest.state, est)
        key = stamp_ns(latest.stamp)
        report.rows.append(_row(key, est, latest.state, truth, recorded=recorded.get(key)))


def _xyz(msg) -> np.ndarray:
    """A PointCloud2 of float32 x, y, z (as the recorder writes a LiDAR sweep) to (N, 3)."""
    fields = {f.name: f.offset for f in msg.fields}
    if [fields.get(c) for c in "xyz"] != [0, 4, 8] or msg.point_step % 4:
        raise ReplayError(f"a PointCloud2 without float32 x, y, z at offsets 0, 4, 8 (fields {fields})")
    data = np.frombuffer(bytes(msg.data), dtype=np.float32).reshape(-1, msg.point_step // 4)
    return np.ascontiguousarray(data[:, :3], dtype=np.float64)


def _options(args) -> tuple[TopicMap, JointMap]:
    return TopicMap.parse(getattr(args, "topics", None)), JointMap.parse(getattr(args, "joints", None))


def replay_command(args) -> int:
    """``palletrack replay SOURCE``: a bag (from ``--record`` or, with ``--topics``, another
    system's) or an Azure Kinect ``.mkv``."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if Path(args.source).suffix.lower() == ".mkv":
        from .kinect import replay_mkv

        return replay_mkv(args.source, out, args)
    topics, joints = _options(args)
    cfg = None
    if args.config is not None:
        from ..config import load_config

        cfg = load_config(args.config, args.overrides)
    report = replay_bag(args.source, cfg, args.overrides, workdir=out, topics=topics, joints=joints,
                        fresh=getattr(args, "fresh", False))
    rows = [{k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in r.__dict__.items()}
            for r in report.rows]
    (out / "replay.json").write_text(json.dumps({"summary": report.summary(), "estimates": rows}, indent=2) + "\n")
    print(report.table())
    png = report.plot(out / "replay.png")
    print(f"wrote {out / 'replay.json'}" + (f", {png}" if png else " (no plot: matplotlib not installed)"))
    return 0

