"""Recording a simulated run as a ROS 2 bag (MCAP) and replaying it through the tracker."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("mujoco", reason="the sim extra is not installed")
pytest.importorskip("rosbags", reason="the bags extra is not installed (pip install 'palletrack[bags]')")

from palletrack.config import load_config  # noqa: E402
from palletrack.control import ScheduledRunner, make_controller  # noqa: E402
from palletrack.experiments.estimates import EstimateRecorder  # noqa: E402
from palletrack.kinematics import make_kinematics  # noqa: E402
from palletrack.record.bag import TOPICS, BagRecorder, BagWriter  # noqa: E402
from palletrack.record.replay import ReplayError, replay_bag  # noqa: E402
from palletrack.sim import UnloadEnv, run_episode  # noqa: E402
from palletrack.tracking import make_tracker  # noqa: E402

pytestmark = pytest.mark.slow
SIM_S = 3.0  # 15 camera frames at 5 Hz: a start and 14 updates


class _Both:
    def __init__(self, *parts):
        self.parts = parts

    def on_reset(self, env, obs):
        for p in self.parts:
            p.on_reset(env, obs)

    def on_step(self, obs, cmd):
        for p in self.parts:
            p.on_step(obs, cmd)

    def on_end(self, log):
        for p in self.parts:
            p.on_end(log)


def _run(bag_path=None):
    env = UnloadEnv(load_config(), "paper-sim-1")
    cfg = env.cfg
    tracker = make_tracker(cfg)
    ctl = make_controller(cfg, "proposed", tracker=tracker, kinematics=make_kinematics(cfg),
                          runner=ScheduledRunner(tracker, cfg.sim.tracker_latency_s))
    est = EstimateRecorder(ctl)
    rec = est if bag_path is None else _Both(est, BagRecorder(bag_path, ctl))
    try:
        log = run_episode(env, ctl, SIM_S, recorder=rec)
    finally:
        env.close()
    return log, est.estimates()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "run"
    log, est = _run(path)
    return path, log, est


def test_recording_does_not_change_the_run(recorded):
    _, log, est = recorded
    log0, est0 = _run()
    assert log.cmd_phase == log0.cmd_phase
    for name in ("t", "cmd_lift_velocity", "cmd_tilt_reference", "cmd_drive_velocity", "state_tilt", "camera_stamp"):
        np.testing.assert_array_equal(getattr(log, name), getattr(log0, name), err_msg=name)
    for name in log.truth:
        np.testing.assert_array_equal(log.truth[name], log0.truth[name], err_msg=name)
    for name in ("relative_tilt", "height_offset", "valid"):
        np.testing.assert_array_equal(getattr(est, name), getattr(est0, name), err_msg=name)


def _decoded(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (mcap_file,) = path.glob("*.mcap")
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        msgs = [(ch.topic, sch.name, m.log_time, dec) for sch, ch, m, dec in reader.iter_decoded_messages()]
    return summary, msgs


def test_mcap_ros2_reader_decodes_every_message(recorded):
    path, log, _ = recorded
    summary, msgs = _decoded(path)
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert sum(summary.statistics.channel_message_counts.values()) == len(msgs)
    topics = {t for t, *_ in msgs}
    assert topics == set(TOPICS)  # every topic has messages in a 3 s run
    by = lambda topic: [d for t, _, _, d in msgs if t == topic]  # noqa: E731
    schemas = {t: s for t, s, *_ in msgs}
    assert schemas["/palletrack/estimate"] == "palletrack_msgs/msg/TrackingEstimate"
    est = by("/palletrack/estimate")
    assert est[0].call == "start" and est[0].start_error == ""
    assert all(e.call == "update" for e in est[1:]) and sum(e.valid for e in est) >= 10
    # header stamps are the data's stamps: the frames' capture times
    frame_stamps = log.camera_stamp[np.isfinite(log.camera_stamp)]
    img = by("/camera/depth/image_raw")
    assert img[0].encoding == "16UC1" and (img[0].width, img[0].height) == (640, 576)
    np.testing.assert_allclose([i.header.stamp.sec + 1e-9 * i.header.stamp.nanosec for i in img], frame_stamps, atol=1e-9)
    info = by("/camera/depth/camera_info")[0]
    assert info.k[0] > 0 and info.k[8] == 1.0
    tf_frames = {t.child_frame_id for m in by("/tf") for t in m.transforms}
    assert tf_frames == {"fork", "camera", "fork_true", "pallet_true", "pallet_estimate"}
    pts = by("/palletrack/pallet_points")
    assert all(500 < p.width <= 4000 for p in pts)
    truth = by("/sim/truth")
    np.testing.assert_allclose([abs(m.relative_tilt) for m in truth], np.abs(log.truth["relative_tilt"]), atol=0)


def test_metadata_is_what_ros2_bag_info_reads(recorded):
    path, _, _ = recorded
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == [f"{path.name}.mcap"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert set(counts) == set(TOPICS) and sum(counts.values()) == info["message_count"]
    assert all(t["topic_metadata"]["serialization_format"] == "cdr" for t in info["topics_with_message_count"])


def test_replay_with_the_recorded_config_gives_identical_estimates(recorded, tmp_path):
    path, _, est = recorded
    report = replay_bag(path, workdir=tmp_path)
    s = report.summary()
    # every update the tracker ran; the last one was still "computing" when the run ended
    assert s["starts"] == 1 and s["updates"] == int(np.sum(np.isfinite(est.valid))) + 1
    assert s["identical"], s  # bit for bit: same frames, states, calls, seeds
    assert s["error_rms_replayed_deg"] == s["error_rms_recorded_deg"] < 0.1


def test_replay_with_another_setting_runs_and_reports(recorded, tmp_path):
    path, _, est = recorded
    report = replay_bag(path, overrides=["tracker.num_measured_points=1500"], workdir=tmp_path)
    s = report.summary()
    assert s["updates"] == int(np.sum(np.isfinite(est.valid))) + 1 and s["overrides"] == ["tracker.num_measured_points=1500"]
    assert not s["identical"]
    assert "replayed" in report.table()


def test_replay_from_the_millimetre_image_is_close_not_identical(recorded, tmp_path):
    from palletrack.record.source import TopicMap

    path, _, _ = recorded
    s = replay_bag(path, workdir=tmp_path, topics=TopicMap.parse("depth=/camera/depth/image_raw")).summary()
    assert s["mode"] == "recorded calls" and s["validity_differs"] == 0
    assert 0 < s["max_abs_diff_relative_tilt_deg"] < 0.02 and s["max_abs_diff_height_offset_m"] < 1e-3, s


def test_fresh_replay_gives_the_tracker_the_state_the_controller_interpolated(recorded, tmp_path):
    """Frames mode: StateHistory over /truck/state, fed what had arrived with each frame,
    gives the tracker the very state the controller gave it (recorded with each call)."""
    from palletrack.record.source import RecordedBag, stamp_s, truck_state

    path, _, _ = recorded
    report = replay_bag(path, workdir=tmp_path, fresh=True)
    assert report.mode == "frames" and report.starts == 1 and len(report.rows) >= 12
    calls = {round(stamp_s(c), 9): truck_state(c.state) for _, c in RecordedBag(path, {"/palletrack/estimate"}).topics["/palletrack/estimate"]}
    matched = [(r, calls[round(r.stamp, 9)]) for r in report.rows if round(r.stamp, 9) in calls]
    assert len(matched) >= 12
    for row, st in matched:
        assert (row.state_tilt, row.state_fork_height, row.state_reach) == pytest.approx((st.tilt, st.fork_height, st.reach), abs=1e-12)


def test_replay_command_with_another_setting_writes_the_error_table_and_a_plot(recorded, tmp_path, capsys):
    from palletrack.cli import main

    path, _, _ = recorded
    out = tmp_path / "out"
    assert main(["replay", str(path), "--out", str(out), "--set", "tracker.num_measured_points=800"]) == 0
    text = capsys.readouterr().out
    assert "tilt RMS°" in text and "height RMS mm" in text and "identical: False" in text
    rec = [line for line in text.splitlines() if line.startswith(("recorded", "replayed"))]
    assert len(rec) == 2 and all(len(line.split()) == 6 for line in rec), rec
    png = (out / "replay.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    import json

    summary = json.loads((out / "replay.json").read_text())["summary"]
    assert summary["error_replayed"]["n"] > 0 and summary["overrides"] == ["tracker.num_measured_points=800"]


def test_a_bag_without_depth_is_a_one_line_error(tmp_path):
    path = tmp_path / "nodepth"
    with BagWriter(path) as bag:
        m = bag.msgs
        bag.write("/palletrack/config", 0.0, m.string("{}"))
        bag.write("/palletrack/phase", 0.0, m.phase(0.0, "idle", None, None))
    with pytest.raises(ReplayError) as err:
        replay_bag(path, workdir=tmp_path)
    text = str(err.value)
    assert "\n" not in text and "no messages on /camera/depth/image_raw" in text
    assert "topics present: /palletrack/config, /palletrack/phase" in text


def test_a_directory_that_is_no_bag_is_an_error(tmp_path):
    with pytest.raises(ReplayError, match="not a ROS 2 bag"):
        replay_bag(tmp_path)


def test_foxglove_layout_refers_to_recorded_topics_and_fields(recorded):
    import json
    import re
    from pathlib import Path

    path, _, _ = recorded
    layout = json.loads((Path(__file__).parents[1] / "docs" / "foxglove-layout.json").read_text())
    _, msgs = _decoded(path)
    first = {}
    for topic, _, _, dec in msgs:
        first.setdefault(topic, dec)
    refs = []
    for panel in layout["configById"].values():
        refs += [p["value"] for p in panel.get("paths", [])]
        if "imageMode" in panel:
            refs += [panel["imageMode"]["imageTopic"], panel["imageMode"]["calibrationTopic"]]
        refs += list(panel.get("topics", {}))
    assert len(refs) >= 9
    for ref in refs:
        m = re.fullmatch(r"(/[\w/]+)(\{[^}]*\})?(?:\.(\w+))?", ref)
        assert m, ref
        topic, _, fld = m.groups()
        assert topic in first, ref
        if fld:
            assert hasattr(first[topic], fld), ref



MAST_GUARD = Path(__file__).resolve().parents[1] / "src" / "palletrack" / "configs" / "mast-guard.yaml"


@pytest.fixture(scope="module")
def recorded_two(tmp_path_factory):
    """3 s of tall-carton-1.2 with the mast and guard cameras, recorded."""
    from palletrack.tracking import make_multi_tracker

    path = tmp_path_factory.mktemp("bags") / "two"
    env = UnloadEnv(load_config(MAST_GUARD), "tall-carton-1.2")
    cfg = env.cfg
    tracker = make_multi_tracker(cfg)
    ctl = make_controller(cfg, "proposed", tracker=tracker, kinematics=make_kinematics(cfg),
                          runner=ScheduledRunner(tracker, cfg.sim.tracker_latency_s))
    est = EstimateRecorder(ctl)
    try:
        log = run_episode(env, ctl, SIM_S, recorder=_Both(est, BagRecorder(path, ctl)))
    finally:
        env.close()
    return path, log, est.estimates(), cfg


def test_several_sensors_are_recorded_each_on_its_topics_each_frame_once(recorded_two):
    from palletrack.kinematics import make_sensors

    path, log, est, cfg = recorded_two
    _, msgs = _decoded(path)
    by = lambda topic: [d for t, _, _, d in msgs if t == topic]  # noqa: E731
    stamps = lambda topic: [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in by(topic)]  # noqa: E731
    mast, guard = stamps("/camera/depth/image_raw"), stamps("/guard/depth/image_raw")
    # both cameras at 5 Hz, captured together: a frame each per frame the loop took, none written twice
    assert len(mast) == len(guard) == int(np.isfinite(log.camera_stamp).sum()) >= 15
    assert mast == guard == sorted(set(mast))
    assert stamps("/guard/depth/image_float") == guard and stamps("/guard/depth/camera_info") == guard
    g = make_sensors(cfg)[1].camera
    info = by("/guard/depth/camera_info")[0]
    assert (info.width, info.height) == (g.width, g.height) and info.k[0] == pytest.approx(g.fx)
    # the multi-sensor tracker's calls are in the bag: each estimate the controller got, bit for bit
    calls = [e for e in by("/palletrack/estimate") if e.call == "update"]
    got = {round(float(e.header.stamp.sec + 1e-9 * e.header.stamp.nanosec), 6): e.relative_tilt for e in calls if e.valid}
    assert len(got) >= 10
    ok = np.isfinite(est.relative_tilt)
    assert set(np.round(est.relative_tilt[ok], 12)) <= {round(v, 12) for v in got.values()}


def test_a_bag_of_several_sensors_replays_its_bundles_of_frames(recorded_two, tmp_path):
    path, _, est, _ = recorded_two
    with pytest.raises(ReplayError, match=r"recorded with several sensors \(mast, guard; sensors:\).*--fresh re-tracks"):
        replay_bag(path, workdir=tmp_path)
    report = replay_bag(path, workdir=tmp_path, fresh=True)
    s = report.summary()
    assert s["mode"] == "frames of mast, guard" and s["starts"] == 1 and not report.start_errors
    # every bundle of frames tracked on both cameras: at least as many updates as the run made
    # (it dropped none: the replay has no latency), all valid, close to the truth
    assert s["updates"] >= int(np.sum(np.isfinite(est.valid)))
    assert all(r.replayed_valid for r in report.rows)
    assert s["error_rms_replayed_deg"] < 0.1
    # the reference camera alone, when asked: another tracker on the same frames; by default it
    # does not start on a 1.2 m load (it cannot check it for a lean), with the rule off it does
    refused = replay_bag(path, overrides=["sensors=[]"], workdir=tmp_path, fresh=True)
    assert refused.summary()["updates"] == 0 and "load_check_required_above_m" in str(refused.start_errors)
    alone = replay_bag(path, overrides=["sensors=[]", "tracker.load_check_required_above_m=null"], workdir=tmp_path,
                       fresh=True).summary()
    assert alone["mode"] == "frames" and alone["updates"] == s["updates"]
