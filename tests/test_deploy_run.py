"""``palletrack run`` against a scripted fake truck (a CommandLink in a thread) and a
synthetic zenoh camera: start-up, fault bits, a mismatched camera, no truck. No MuJoCo.

Each case runs in a fresh interpreter (:func:`palletrack.deploy.zenoh_io.in_fresh_process`):
zenoh's threads would otherwise stay in the test process, which later tests fork."""

from __future__ import annotations

import math
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("zenoh")

from palletrack.config import load_config  # noqa: E402
from palletrack.deploy import ros_msgs as rm  # noqa: E402
from palletrack.deploy.on_truck import EXIT_HALTED, EXIT_STARTUP, RunOptions, run_on_truck  # noqa: E402
from palletrack.deploy.zenoh_io import in_fresh_process, open_session  # noqa: E402
from palletrack.kinematics import ForkState, make_camera  # noqa: E402
from palletrack.link import CommandLink, LinkPhase, TruckStatus  # noqa: E402


def _port(kind) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeTruck:
    """States at 50 Hz from a CommandLink; ``fault`` is OR-ed into the status once set. Records
    every command it accepted; publishes a flat depth image with ``fx_scale`` x the config's fx
    in its CameraInfo at 5 Hz."""

    def __init__(self, cfg, fx_scale: float = 1.0):
        self.cfg = cfg
        self.udp = _port(socket.SOCK_DGRAM)
        self.endpoint = f"tcp/127.0.0.1:{_port(socket.SOCK_STREAM)}"
        self.link = CommandLink(f"127.0.0.1:{self.udp}", timeout_s=0.2)
        self.session = open_session(listen=[self.endpoint])
        lc = cfg.link
        self.pub_img = self.session.declare_publisher(rm.topic_key(lc.domain_id, lc.image_topic, rm.IMAGE_TYPE))
        self.pub_info = self.session.declare_publisher(rm.topic_key(lc.domain_id, lc.info_topic, rm.CAMERA_INFO_TYPE))
        self.intr = make_camera(cfg)
        self.fx_scale = fx_scale
        self.fault = TruckStatus(0)
        self.commands = []
        self.armed_at: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        i = self.intr
        k = (i.fx * self.fx_scale, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0)
        depth = np.full((i.height, i.width), 1.2)
        n = 0
        while not self._stop.is_set():
            cmd = self.link.poll()
            if cmd is not None and (not self.commands or self.commands[-1] is not cmd):
                self.commands.append(cmd)
            if self.armed_at is None and self.link.watchdog.armed:
                self.armed_at = time.monotonic()
            state = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True, odometry=0.0)
            self.link.send_state(state, self.fault)
            if n % 10 == 0:
                stamp = rm.Stamp.from_ns(time.monotonic_ns())
                self.pub_info.put(rm.encode_camera_info(rm.CameraInfo(stamp, "c", i.height, i.width, "plumb_bob", (0.0,) * 5, k)))
                self.pub_img.put(rm.encode_image(rm.depth_image(stamp, "c", depth + 1e-3 * np.random.default_rng(n).standard_normal(depth.shape))))
            n += 1
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.link.close()
        self.session.close()


def _opts(truck: FakeTruck, **kw) -> RunOptions:
    return RunOptions(truck=f"127.0.0.1:{truck.udp}", zenoh_connect=[truck.endpoint], connect_timeout_s=10.0,
                      linger_s=0.1, **kw)


def _run(truck: FakeTruck, opts: RunOptions) -> tuple[int, str]:
    lines: list[str] = []
    try:
        return run_on_truck(truck.cfg, opts, log=lines.append), "\n".join(lines)
    finally:
        truck.close()


def _estop_when_lowering(truck: FakeTruck, after_s: float = 0.1) -> None:
    t_end = time.monotonic() + 20.0
    while not any(c.phase is LinkPhase.LOWERING for c in truck.commands) and time.monotonic() < t_end:
        time.sleep(0.01)
    time.sleep(after_s)
    truck.fault = TruckStatus.ESTOP


def _estop_case():
    truck = FakeTruck(load_config())
    threading.Thread(target=_estop_when_lowering, args=(truck,), daemon=True).start()
    rc, log = _run(truck, _opts(truck))
    return rc, log, truck.commands


def _mismatch_case():
    truck = FakeTruck(load_config(), fx_scale=1.2)
    rc, log = _run(truck, _opts(truck))
    return rc, log, truck.commands


def _no_truck_case():
    lines: list[str] = []
    opts = RunOptions(truck=f"127.0.0.1:{_port(socket.SOCK_DGRAM)}",
                      zenoh_connect=[f"tcp/127.0.0.1:{_port(socket.SOCK_STREAM)}"], connect_timeout_s=0.5)
    return run_on_truck(load_config(), opts, log=lines.append), "\n".join(lines)


def test_arms_with_stop_commands_then_halts_on_a_fault_bit():
    rc, log, cmds = in_fresh_process(_estop_case)
    assert rc == EXIT_HALTED, log
    assert "truck reports ESTOP" in log
    assert cmds[0].stop and cmds[0].phase is LinkPhase.IDLE  # start-up: stop commands until armed
    assert any(c.phase is LinkPhase.LOWERING and not c.stop for c in cmds)
    assert cmds[-1].stop and cmds[-1].phase is LinkPhase.HALTED  # and stop commands at the end


def test_a_camera_that_does_not_match_the_config_stops_the_start():
    rc, log, cmds = in_fresh_process(_mismatch_case)
    assert rc == EXIT_STARTUP, log
    assert "does not match the config's camera" in log and "/camera/depth/image_raw" in log and "fx" in log
    assert all(c.stop for c in cmds)  # it never asked for motion


def test_no_truck_is_a_startup_error():
    rc, log = in_fresh_process(_no_truck_case)
    assert rc == EXIT_STARTUP
    assert "no valid truck state" in log and "no depth frame" in log


def _record_case(path: str):
    from palletrack.record.replay import RecordedBag

    truck = FakeTruck(load_config())
    threading.Thread(target=_estop_when_lowering, args=(truck, 1.0), daemon=True).start()
    rc, log = _run(truck, _opts(truck, record=Path(path)))
    bag = RecordedBag(path)
    out = {topic: [(t, _stamp(m)) for t, m in msgs] for topic, msgs in bag.topics.items()}
    states = bag.topics.get("/truck/state", [])
    return rc, log, out, [m.truck_stamp for _, m in states], truck.link.receiver.accepted


def _stamp(msg) -> float | None:
    h = getattr(msg, "header", None)
    return None if h is None else h.stamp.sec + h.stamp.nanosec * 1e-9


def test_record_writes_the_run_as_received(tmp_path):
    pytest.importorskip("rosbags")
    rc, log, topics, truck_stamps, n_accepted = in_fresh_process(_record_case, str(tmp_path / "bag"))
    assert rc == EXIT_HALTED, log
    assert "recorded" in log and "failed" not in log, log
    for topic in ("/truck/state", "/palletrack/command", "/palletrack/phase", "/camera/depth/image_raw",
                  "/camera/depth/image_float", "/camera/depth/camera_info", "/palletrack/estimate", "/tf",
                  "/palletrack/config"):
        assert topics.get(topic), (topic, sorted(topics))
    assert "/sim/truth" not in topics  # no simulator on this side
    commands, states = topics["/palletrack/command"], topics["/truck/state"]
    # one command per controller step; the truck's commands also include the stop commands of
    # the start-up and the exit, which are not steps
    assert 5 < len(commands) < n_accepted
    # every state received while the controller ran, once (the fake truck's 50 Hz is a thread
    # of this process: under load it sends fewer than the loop steps)
    assert len(commands) / 4 < len(states) <= len(commands) * 1.25 + 2, (len(states), len(commands))
    assert truck_stamps == sorted(set(truck_stamps)) and all(math.isfinite(ts) for ts in truck_stamps)
    # receive stamps: increasing, and never later than the tick that wrote them
    rx = [s for _, s in states]
    assert rx == sorted(rx) and all(s <= t * 1e-9 + 1e-6 for (t, s) in states)
    # frames: at 5 Hz, each written once
    frames = [s for _, s in topics["/camera/depth/image_raw"]]
    assert len(frames) == len(set(frames)) >= 1
    phases = topics["/palletrack/phase"]
    assert len(phases) >= 2  # lowering, then halted
