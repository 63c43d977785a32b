"""Bags written by another system (other topic names, JointState truck state, camera info
with distortion): replay with --topics/--joints, the state at each frame's stamp, frames/PLY."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="the bags extra is not installed (pip install 'palletrack[bags]')")

from palletrack.config import load_config  # noqa: E402
from palletrack.kinematics import make_camera, make_kinematics  # noqa: E402
from palletrack.record.bag import BagWriter, depth_mm  # noqa: E402
from palletrack.record.replay import ReplayError, replay_bag  # noqa: E402
from palletrack.record.source import JointMap, TopicMap  # noqa: E402
from palletrack.synthetic import DepthNoise, descent_sequence, make_synthetic_camera, pallet_model  # noqa: E402

CFG = load_config()
KIN = make_kinematics(CFG)
INTR = make_camera(CFG)
DEPTH, INFO, JOINTS = "/k4a/depth/image_raw", "/k4a/depth/camera_info", "/forklift/joint_states"
FOREIGN = {DEPTH: "sensor_msgs/msg/Image", INFO: "sensor_msgs/msg/CameraInfo", JOINTS: "sensor_msgs/msg/JointState",
           "/k4a/imu": "sensor_msgs/msg/Imu"}
TOPICS = f"depth={DEPTH},info={INFO},state={JOINTS}"
NAMES = "reach=mast_reach,fork_height=lift,tilt=-mast_tilt,limit_switch=heel_switch"
LATENCY_S = 0.03  # a frame reaches the recorder 30 ms after its capture stamp
STATE_DT, STATE_PHASE = 0.02, 0.007  # 50 Hz truck states, never at a frame's stamp
T0 = 0.05  # the bag's clock at the descent's start


def _joint_state(bag, t, s):
    T = bag.ts.types
    return T["sensor_msgs/msg/JointState"](
        header=bag.msgs.header(t, "base_link"), name=["lift", "mast_reach", "mast_tilt", "heel_switch", "steer"],
        position=np.array([s.fork_height, s.reach, -s.tilt, float(s.limit_switch), 0.3]),
        velocity=np.zeros(5), effort=np.zeros(5))


def _state_at(frames, t):
    """The descent's state at t: linear between the frames' states (the script is linear in t)."""
    ts = np.array([f.state.stamp for f in frames])
    from palletrack.kinematics import ForkState

    a = {k: np.interp(t, ts, [getattr(f.state, k) for f in frames]) for k in ("reach", "fork_height", "tilt")}
    return ForkState(**a, limit_switch=bool(frames[min(np.searchsorted(ts, t), len(frames) - 1)].state.limit_switch), stamp=t)


@pytest.fixture(scope="module")
def descent():
    cam = make_synthetic_camera(CFG, DepthNoise(sigma_m=0.002), seed=3)
    P = CFG.pallet
    model = pallet_model(P.length_m, P.width_m, P.height_m, P.deck_thickness_m, load="carton")
    return list(descent_sequence(KIN, cam, model, P.height_m, descent=0.12, speed=0.05, rate_hz=10.0))


def _write(path, frames, with_depth=True, d=(0.0,) * 5):
    recorded = frames[:-1]  # the states go on to the last frame's stamp (the script ends there)
    t_end = T0 + frames[-1].state.stamp
    events = []
    for f in recorded:
        t = T0 + f.state.stamp
        if with_depth:
            events.append((t + LATENCY_S, DEPTH, ("img", t, f.points_C[..., 2])))
            events.append((t + LATENCY_S, INFO, ("info", t, None)))
    k = 0
    while k * STATE_DT + STATE_PHASE <= t_end:
        t = k * STATE_DT + STATE_PHASE
        events.append((t, JOINTS, ("state", t, _state_at(frames, t - T0))))
        k += 1
    events.sort(key=lambda e: e[0])
    with BagWriter(path, topics=FOREIGN) as bag:
        m = bag.msgs
        for log_t, topic, (kind, t, x) in events:
            if kind == "img":
                bag.write(topic, log_t, m.depth_image(t, depth_mm(x), "16UC1", "depth_camera_link"))
            elif kind == "info":
                bag.write(topic, log_t, m.camera_info(t, INTR, "depth_camera_link", "plumb_bob", d))
            else:
                bag.write(topic, log_t, _joint_state(bag, t, x))
    return recorded


@pytest.fixture(scope="module")
def foreign(descent, tmp_path_factory):
    path = tmp_path_factory.mktemp("foreign") / "k4a_forklift"
    return path, _write(path, descent)


def test_a_foreign_bag_replays_with_the_topic_and_joint_mapping(foreign, tmp_path):
    path, recorded = foreign
    # interpolated, not smoothed (controller.state_smoothing_s): the script's height holds
    # still up to its first frame, then falls; a line through the 0.2 s of readings across
    # that corner is off by up to 0.5 mm; and no start settle (controller.start_settle_s):
    # the script's first frame starts the tracker
    cfg = load_config(overrides={"controller.state_smoothing_s": 0.0, "controller.start_settle_s": 0.0})
    report = replay_bag(path, cfg, workdir=tmp_path, topics=TopicMap.parse(TOPICS), joints=JointMap.parse(NAMES))
    assert report.mode == "frames" and report.starts == 1 and not report.start_errors
    assert len(report.rows) == len(recorded) - 1  # the first frame started the tracker
    truth = {round(f.state.stamp, 6): f for f in recorded}
    for row in report.rows:
        f = truth[round(row.stamp - T0, 6)]
        # the state at the frame's capture stamp, interpolated between the 50 Hz joint
        # states (fork height is linear in t: exact); not the newest state, 30 ms later
        assert row.state_fork_height == pytest.approx(f.state.fork_height, abs=1e-9)
        assert math.degrees(abs(row.state_tilt - f.state.tilt)) < 0.01
        assert row.replayed_valid, row.replayed_reason
        assert abs(math.degrees(row.replayed_relative_tilt - f.truth.relative_tilt)) < 0.1
        assert abs(row.replayed_height_offset - f.truth.height_offset) < 3e-3
    s = report.summary()
    assert s["validity_differs"] is None and not s["identical"]  # nothing recorded to compare with


def test_without_the_mapping_a_foreign_bag_is_a_one_line_error_listing_its_topics(foreign, tmp_path):
    path, _ = foreign
    with pytest.raises(ReplayError) as err:
        replay_bag(path, load_config(), workdir=tmp_path, topics=TopicMap.parse(f"depth={DEPTH},info={INFO}"))
    text = str(err.value)
    assert "\n" not in text and "/truck/state" in text and JOINTS in text
    assert "/k4a/imu" not in text  # a connection without messages is not "present"
    with pytest.raises(ReplayError, match="no joint 'reach' for reach .*mast_reach"):
        replay_bag(path, load_config(), workdir=tmp_path, topics=TopicMap.parse(TOPICS))


def test_a_bag_without_depth_is_a_one_line_error_listing_the_topics_present(descent, tmp_path):
    path = tmp_path / "nodepth"
    _write(path, descent[:7], with_depth=False)
    with pytest.raises(ReplayError) as err:
        replay_bag(path, load_config(), workdir=tmp_path, topics=TopicMap.parse(TOPICS), joints=JointMap.parse(NAMES))
    text = str(err.value)
    assert "\n" not in text and "no messages on" in text
    assert f"topics present: {JOINTS}" in text


def test_camera_info_that_differs_from_the_config_is_an_error_naming_both(foreign, tmp_path):
    path, _ = foreign
    other = load_config(overrides=["camera.hfov_deg=70"])
    with pytest.raises(ReplayError) as err:
        replay_bag(path, other, workdir=tmp_path, topics=TopicMap.parse(TOPICS), joints=JointMap.parse(NAMES))
    text = str(err.value)
    fx_bag, fx_cfg = INTR.fx, make_camera(other).fx
    assert "\n" not in text and INFO in text and f"fx {fx_bag:.2f} vs {fx_cfg:.2f}" in text


def test_frames_lists_a_foreign_bag_and_writes_a_ply_unprojected_with_the_distortion(descent, tmp_path, capsys):
    from palletrack.cli import main

    d = (-0.05, 0.01, 1e-3, -5e-4, 0.0)  # plumb_bob: k1 k2 p1 p2 k3
    path = tmp_path / "distorted"
    recorded = _write(path, descent[:7], d=d)
    ply = tmp_path / "f.ply"
    assert main(["frames", str(path), "--topics", TOPICS, "--ply", str(ply), "--frame", "1"]) == 0
    out = capsys.readouterr().out
    assert f"{len(recorded)} frame(s)" in out and out.count("640x576") == len(recorded)
    header, _, body = ply.read_bytes().partition(b"end_header\n")
    n = int(header.split(b"element vertex ")[1].split(b"\n")[0])
    pts = np.frombuffer(body, dtype="<f4").reshape(n, 3)
    z_mm = depth_mm(recorded[1].points_C[..., 2])
    assert n == np.count_nonzero(z_mm)
    # the points re-project through the lens model (OpenCV's equations) onto their pixels
    x, y = pts[:, 0] / pts[:, 2], pts[:, 1] / pts[:, 2]
    k1, k2, p1, p2, k3 = d
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    u = INTR.fx * (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)) + INTR.cx
    v = INTR.fy * (y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y) + INTR.cy
    assert np.max(np.abs(u - np.rint(u))) < 1e-3 and np.max(np.abs(v - np.rint(v))) < 1e-3
    vv, uu = np.nonzero(z_mm)
    np.testing.assert_allclose(np.sort(pts[:, 2]), np.sort(z_mm[vv, uu] * 1e-3), atol=1e-6)
    # and they are not where a pinhole would put them (the distortion was used)
    assert np.max(np.abs(x - (uu - INTR.cx) / INTR.fx)) > 1e-3
