"""Deployment pieces without the simulator: CDR depth messages, rmw_zenoh keys, depth
unprojection and the intrinsics check, the clock offset, the zenoh depth source, the
fault-injecting proxy, the CLI's refusals."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.deploy import ros_msgs as rm
from palletrack.deploy.camera import (
    CameraMismatch,
    ClockOffset,
    Unprojector,
    check_intrinsics,
    info_topic_beside,
    parse_camera_spec,
)
from palletrack.deploy.errors import SetupError
from palletrack.deploy.proxy import Faults, UdpProxy
from palletrack.kinematics import CameraIntrinsics, distortion, make_camera

# sensor_msgs/Image, stamp 5 s 123 ns, frame "depth_camera_link", 2x3 16UC1
# [[500, 0, 1234], [3000, 0, 2000]] mm: bytes as rosbags 0.11.9 serializes them (ROS 2 Humble)
GOLDEN_IMAGE = bytes.fromhex(
    "00010000050000007b0000001200000064657074685f63616d6572615f6c696e6b000000020000000300000006000000"
    "3136554331000000060000000c000000f4010000d204b80b0000d007"
)


def _intrinsics(w=64, h=48, f=50.0) -> CameraIntrinsics:
    return CameraIntrinsics(width=w, height=h, fx=f, fy=f * 1.01, cx=(w - 1) / 2, cy=(h - 1) / 2, min_depth=0.3, max_depth=5.0)


def test_image_encodes_like_ros2_cdr_and_round_trips():
    depth = np.array([[0.5, np.nan, 1.2341], [3.0, 0.0, 2.0]])
    img = rm.depth_image(rm.Stamp(5, 123), "depth_camera_link", depth)
    data = rm.encode_image(img)
    assert data == GOLDEN_IMAGE
    back = rm.decode_image(data)
    assert (back.height, back.width, back.encoding, back.step, back.stamp) == (2, 3, "16UC1", 6, rm.Stamp(5, 123))
    z = rm.image_depth_m(back)
    np.testing.assert_allclose(z[~np.isnan(z)], [0.5, 1.234, 3.0, 2.0], atol=1e-6)
    assert np.isnan(z[0, 1]) and np.isnan(z[1, 1])  # NaN and 0 m are invalid: 0 mm


def test_32fc1_is_exact_and_big_endian_16uc1_decodes():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 3.0, (4, 5)).astype(np.float32)
    depth[1, 2] = np.nan
    z = rm.image_depth_m(rm.decode_image(rm.encode_image(rm.depth_image(rm.Stamp(1, 2), "c", depth, "32FC1"))))
    np.testing.assert_array_equal(z, depth)
    mm = np.array([[1000, 0]], dtype=">u2")
    img = rm.Image(rm.Stamp(0, 0), "c", 1, 2, "16UC1", True, 4, mm.tobytes())
    np.testing.assert_array_equal(rm.image_depth_m(img), np.array([[1.0, np.nan]], dtype=np.float32))


def test_camera_info_round_trips():
    info = rm.CameraInfo(rm.Stamp(7, 8), "f", 576, 640, "rational_polynomial", (0.5, -0.02, 1e-5, -7e-5, 0.0, 0.9, 0.09, -0.01),
                         (504.6, 0.0, 332.8, 0.0, 504.7, 348.8, 0.0, 0.0, 1.0), roi=(1, 2, 3, 4, True))
    assert rm.decode_camera_info(rm.encode_camera_info(info)) == info
    assert info.p[:3] == (504.6, 0.0, 332.8)  # P built from K


@pytest.mark.parametrize("cut", [0, 3, 10, 40, len(GOLDEN_IMAGE) - 1])
def test_truncated_or_foreign_bytes_are_cdr_errors(cut):
    with pytest.raises(rm.CdrError):
        rm.decode_image(GOLDEN_IMAGE[:cut])
    with pytest.raises(rm.CdrError, match="encapsulation"):
        rm.decode_image(b"\x00\x03\x00\x00" + GOLDEN_IMAGE[4:])


def test_unsupported_encoding_is_refused():
    img = rm.Image(rm.Stamp(0, 0), "c", 1, 1, "rgb8", False, 3, b"\x00\x00\x00")
    with pytest.raises(rm.CdrError, match="rgb8"):
        rm.image_depth_m(img)


def test_against_rosbags_when_installed():
    rosbags = pytest.importorskip("rosbags.typesys")
    ts = rosbags.get_typestore(rosbags.Stores.ROS2_HUMBLE)
    assert ts.hash_rihs01("sensor_msgs/msg/Image") == rm.IMAGE_TYPE[1]
    assert ts.hash_rihs01("sensor_msgs/msg/CameraInfo") == rm.CAMERA_INFO_TYPE[1]
    T = ts.types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=7, nanosec=8), frame_id="f")
    info = rm.CameraInfo(rm.Stamp(7, 8), "f", 576, 640, "plumb_bob", (0.1, 0.2, 0.0, 0.0, 0.3),
                         (417.0, 0.0, 319.5, 0.0, 452.1, 287.5, 0.0, 0.0, 1.0))
    ref = T["sensor_msgs/msg/CameraInfo"](
        header=header, height=576, width=640, distortion_model="plumb_bob", d=np.array(info.d), k=np.array(info.k),
        r=np.array(info.r), p=np.array(info.p), binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
    assert bytes(ts.serialize_cdr(ref, "sensor_msgs/msg/CameraInfo")) == rm.encode_camera_info(info)


def test_topic_keys_follow_rmw_zenoh():
    assert rm.topic_key(0, "/camera/depth/image_raw", rm.IMAGE_TYPE) == (
        "0/camera/depth/image_raw/sensor_msgs::msg::dds_::Image_/" + rm.IMAGE_TYPE[1])
    assert rm.topic_key(3, "/cam/info", rm.CAMERA_INFO_TYPE).startswith("3/cam/info/sensor_msgs::msg::dds_::CameraInfo_/RIHS01_")
    for bad in ("/", "/a//b", "/a/*"):
        with pytest.raises(ValueError):
            rm.topic_key(0, bad, rm.IMAGE_TYPE)


def test_pinhole_unprojection_matches_the_intrinsics():
    intr = _intrinsics()
    depth = np.random.default_rng(1).uniform(0.5, 2.0, (intr.height, intr.width)).astype(np.float32)
    np.testing.assert_allclose(Unprojector(intr).cloud(depth), intr.unproject(depth), rtol=1e-6)
    with pytest.raises(rm.CdrError, match="camera info says 64x48"):
        Unprojector(intr).cloud(depth[:-1])


@pytest.mark.parametrize("model,d", [
    ("plumb_bob", (-0.2, 0.05, 1e-3, -5e-4, 0.0)),
    ("rational_polynomial", (0.5479, -0.0210, 2.06e-5, -7.21e-5, -0.0027, 0.8897, 0.0861, -0.0139)),  # a real Kinect
])
def test_distorted_rays_project_back_onto_their_pixels(model, d):
    # the Azure Kinect's NFOV unbinned depth camera (NOTES.md); pixels within its valid radius
    intr = CameraIntrinsics(width=640, height=576, fx=504.61, fy=504.73, cx=332.78, cy=348.83, min_depth=0.5, max_depth=3.86)
    rays = Unprojector(intr, model, d).rays.astype(np.float64)
    xd, yd = distortion.distort(rays[..., 0], rays[..., 1], distortion.coefficients(model, d))
    u, v = intr.fx * xd + intr.cx, intr.fy * yd + intr.cy
    uu, vv = np.meshgrid(np.arange(640.0), np.arange(576.0))
    inside = np.hypot((uu - intr.cx) / intr.fx, (vv - intr.cy) / intr.fy) < 0.6
    assert np.abs(u - uu)[inside].max() < 1e-3 and np.abs(v - vv)[inside].max() < 1e-3  # px


def test_intrinsics_mismatch_names_both_cameras():
    cfg_cam = make_camera(load_config())
    check_intrinsics("zenoh", cfg_cam, cfg_cam)
    kinect = CameraIntrinsics(width=640, height=576, fx=504.61, fy=504.73, cx=332.78, cy=348.83, min_depth=0.5, max_depth=3.86)
    with pytest.raises(CameraMismatch) as e:
        check_intrinsics("/camera/depth/image_raw", kinect, cfg_cam)
    text = str(e.value)
    assert "/camera/depth/image_raw" in text and "config" in text
    assert f"fx 504.61 vs {cfg_cam.fx:.2f}" in text and "camera.focal_px" in text
    assert "cx 332.78 vs 319.50 px (camera.principal_point_px)" in text
    # configured as the calibrated unit it is, the same camera is accepted
    calibrated = make_camera(load_config(overrides=["camera.focal_px=[504.61, 504.73]",
                                                    "camera.principal_point_px=[332.78, 348.83]"]))
    check_intrinsics("/camera/depth/image_raw", kinect, calibrated)
    with pytest.raises(CameraMismatch, match="size 320x288 vs 640x576"):
        check_intrinsics("x", _intrinsics(320, 288, cfg_cam.fx), cfg_cam)


def test_clock_offset_takes_the_least_delayed_state():
    off = ClockOffset(window_s=1.0)
    assert off.to_local(1.0) is None
    for i, delay in enumerate([0.004, 0.001, 0.009]):
        off.add(100.0 + 0.02 * i, 5.0 + 0.02 * i + delay)  # truck clock 95 s ahead
    assert off.offset == pytest.approx(-95.0 + 0.001)
    off.add(110.0, 15.0 + 0.003)  # the old samples leave the window
    assert off.offset == pytest.approx(-95.0 + 0.003)


def test_camera_specs():
    assert parse_camera_spec("zenoh", "/camera/depth/image_raw") == ("zenoh", "/camera/depth/image_raw")
    assert parse_camera_spec("zenoh:/front/depth/image_rect", "/x") == ("zenoh", "/front/depth/image_rect")
    assert parse_camera_spec("azure-kinect", "/x") == ("azure-kinect", None)
    with pytest.raises(SetupError, match="expected zenoh"):
        parse_camera_spec("realsense", "/x")
    assert info_topic_beside("/front/depth/image_rect") == "/front/depth/camera_info"


def _zenoh_source_case():
    from palletrack.deploy.camera import ZenohDepthSource
    from palletrack.deploy.zenoh_io import open_session

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    intr = _intrinsics()
    pub_s = open_session(listen=[endpoint])
    sub_s = open_session(connect=[endpoint])
    try:
        src = ZenohDepthSource(sub_s, "/cam/depth/image_raw", "/cam/depth/camera_info", 0, intr, time.monotonic)
        img_pub = pub_s.declare_publisher(src.image_key)
        info_pub = pub_s.declare_publisher(src.info_key)
        depth = np.full((intr.height, intr.width), 1.5)
        depth[0, 0] = np.nan
        k = (intr.fx, 0.0, intr.cx, 0.0, intr.fy, intr.cy, 0.0, 0.0, 1.0)
        frame = None
        t_end = time.monotonic() + 10.0
        while frame is None and time.monotonic() < t_end:  # until the subscriptions are matched
            t_sent = time.monotonic()
            info_pub.put(rm.encode_camera_info(rm.CameraInfo(rm.Stamp(1, 0), "c", intr.height, intr.width, "plumb_bob", (0.0,) * 5, k)))
            img_pub.put(rm.encode_image(rm.depth_image(rm.Stamp(1, 0), "c", depth)))
            time.sleep(0.1)
            frame = src.latest()
        assert frame is not None, src.stats()
        assert frame.points_C.shape == (intr.height, intr.width, 3) and frame.points_C.dtype == np.float32
        assert t_sent <= frame.stamp <= time.monotonic()  # stamped on receipt
        np.testing.assert_allclose(frame.points_C[1:, 1:], intr.unproject(depth)[1:, 1:], rtol=1e-6)
        assert np.isnan(frame.points_C[0, 0]).all()
        wrong = (intr.fx * 1.1,) + k[1:]
        info_pub.put(rm.encode_camera_info(rm.CameraInfo(rm.Stamp(2, 0), "c", intr.height, intr.width, "plumb_bob", (0.0,) * 5, wrong)))
        t_end = time.monotonic() + 5.0
        with pytest.raises(CameraMismatch, match="fx"):
            while time.monotonic() < t_end:
                src.latest()
                time.sleep(0.05)
        src.close()
    finally:
        sub_s.close()
        pub_s.close()


def test_zenoh_source_delivers_unprojected_frames_and_refuses_a_mismatch():
    pytest.importorskip("zenoh")
    from palletrack.deploy.zenoh_io import in_fresh_process

    in_fresh_process(_zenoh_source_case)  # zenoh's threads stay out of the test process


def test_proxy_injects_the_faults_it_is_given():
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(0.5)
    px = UdpProxy("127.0.0.1:0", f"127.0.0.1:{sink.getsockname()[1]}",
                  Faults(drop=0.1, duplicate=0.05, reorder=0.05, delay_s=0.02, jitter_s=0.01), seed=3).start()
    src = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n = 200  # the sink is read afterwards: its default receive buffer holds ~256 datagrams
    try:
        t0 = time.monotonic()
        for i in range(n):
            src.sendto(i.to_bytes(4, "little"), px.address)
            time.sleep(0.001)
        got = []
        try:
            while True:
                got.append(int.from_bytes(sink.recv(16), "little"))
        except socket.timeout:
            pass
        assert time.monotonic() - t0 > 0.02
    finally:
        px.close()
        src.close()
        sink.close()
    c = px.counts
    assert c["to_truck_in"] == n
    assert 8 <= c["to_truck_dropped"] <= 35 and 2 <= c["to_truck_duplicated"] <= 20 and c["to_truck_reordered"] >= 2
    assert len(got) == n - c["to_truck_dropped"] + c["to_truck_duplicated"]
    assert any(b < a for a, b in zip(got, got[1:]))  # some arrived out of order


def test_run_refuses_an_existing_bag_and_unknown_cameras(capsys, tmp_path):
    from palletrack.cli import main

    pytest.importorskip("rosbags")
    assert main(["run", "--truck", "127.0.0.1:9", "--camera", "zenoh", "--record", str(tmp_path)]) == 2
    assert "exists: a bag is written to a new directory" in capsys.readouterr().err
    assert main(["run", "--truck", "127.0.0.1:9", "--camera", "realsense"]) == 2
    assert "expected zenoh, zenoh:/TOPIC or azure-kinect" in capsys.readouterr().err
    assert main(["run", "--truck", "nohost:x", "--camera", "zenoh"]) == 2
    assert "HOST:PORT" in capsys.readouterr().err


def test_azure_kinect_without_pyk4a_says_what_to_install(monkeypatch, capsys):
    import importlib.util

    real = importlib.util.find_spec
    if real("pyk4a") is not None:
        pytest.skip("pyk4a is installed here")
    from palletrack.cli import main

    assert main(["run", "--truck", "127.0.0.1:9", "--camera", "azure-kinect"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install 'palletrack[azure-kinect]'" in err[0] and "SDK" in err[0]
