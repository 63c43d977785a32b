"""Reading the real Azure Kinect recording (shared/data/real, MIT) without the Azure Kinect SDK."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("av", reason="the kinect extra is not installed (pip install 'palletrack[kinect]')")

from palletrack.record.kinect import K4aDepthCamera, KinectError, patch_noise, read_mkv  # noqa: E402

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
MKV, CALIB = REAL / "k4a_recording.mkv", REAL / "k4a_calibration.json"
pytestmark = pytest.mark.skipif(not MKV.is_file(), reason=f"the real Kinect recording is not at {MKV}")


@pytest.fixture(scope="module")
def recording():
    return read_mkv(MKV)


@pytest.fixture(scope="module")
def rays(recording):
    return recording[0].ray_table()


def test_depth_track_decodes_as_measured(recording):
    camera, frames = recording
    assert len(frames) == 1
    d = frames[0].depth_mm
    assert d.shape == (576, 640) and d.dtype == np.uint16
    valid = d[d > 0]
    assert (valid.min(), valid.max()) == (165, 3690)
    assert abs(np.median(valid) - 1491) <= 1
    assert abs((1 - frames[0].valid_share) - 0.235) < 0.005


def test_intrinsics_from_the_attachment_equal_the_calibration_file(recording):
    camera, _ = recording
    assert camera == K4aDepthCamera.from_calibration(json.loads(CALIB.read_text()))
    expected = dict(fx=504.61, fy=504.73, cx=332.78, cy=348.83)
    for name, value in expected.items():
        assert getattr(camera, name) == pytest.approx(value, abs=0.01), name
    np.testing.assert_allclose(camera.k, [0.5479, -0.0210, -0.0027, 0.8897, 0.0861, -0.0139], atol=1e-4)
    assert camera.p1 == pytest.approx(2.06e-5, rel=0.01) and camera.p2 == pytest.approx(-7.21e-5, rel=0.01)


def test_ray_table_reprojects_onto_the_pixel_centres(recording, rays):
    camera, _ = recording
    ok = np.isfinite(rays[..., 0])
    assert ok.mean() > 0.95  # only the far corners lie beyond the model's radius
    u, v = camera.distort(rays[..., 0][ok], rays[..., 1][ok])
    uu, vv = np.meshgrid(np.arange(640.0), np.arange(576.0))
    assert np.max(np.hypot(u - uu[ok], v - vv[ok])) < 1e-6  # pixels


def test_ray_table_matches_opencv(recording, rays):
    cv2 = pytest.importorskip("cv2", reason="OpenCV not installed (only a cross-check)")
    camera, _ = recording
    K = np.array([[camera.fx, 0, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1]])
    uu, vv = np.meshgrid(np.arange(640.0), np.arange(576.0))
    pix = np.stack([uu, vv], -1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    xy = cv2.undistortPointsIter(pix, K, camera.opencv_dist, None, None, crit).reshape(576, 640, 2)
    ok = np.isfinite(rays[..., 0])
    assert np.max(np.abs(xy[ok] - rays[..., :2][ok])) < 1e-9


def test_unprojected_table_and_walls_lie_on_planes_within_the_sensor_noise(recording, rays):
    _, frames = recording
    bins = patch_noise(frames[0].points(rays))
    assert [b["lo"] for b in bins][:4] == [0.5, 1.0, 1.5, 2.0]
    for b in bins:
        # Microsoft's spec: random error std <= 17 mm; here well below it, growing with distance
        assert 0.1 < b["median_std_mm"] < 5.0, b
    stds = [b["median_std_mm"] for b in bins]
    assert stds == sorted(stds)


def test_truncated_and_corrupted_copies_give_a_clear_error(tmp_path):
    data = MKV.read_bytes()
    cases = {"truncated.mkv": data[:4000], "corrupted.mkv": data[:64] + bytes(len(data) - 64), "empty.mkv": b""}
    for name, content in cases.items():
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(KinectError) as err:
            read_mkv(p)
        assert str(p) in str(err.value) and "\n" not in str(err.value), name
    with pytest.raises(KinectError, match="no such file"):
        read_mkv(tmp_path / "missing.mkv")


def test_replay_of_the_mkv_reports_frames_noise_and_the_tracker_front_end(tmp_path, capsys):
    from palletrack.cli import main

    assert main(["replay", str(MKV), "--out", str(tmp_path)]) == 0
    out = json.loads((tmp_path / "kinect.json").read_text())
    (frame,) = out["frames"]
    assert (frame["depth_min_mm"], frame["depth_max_mm"]) == (165, 3690)
    assert frame["tracker"].startswith(("started:", "tracking could not start:"))
    assert "median patch std" in capsys.readouterr().out


def test_ray_noise_recovers_a_known_depth_noise_on_a_slanted_plane():
    from palletrack.config import load_config
    from palletrack.kinematics import make_camera
    from palletrack.record.noise import ray_noise

    rays = make_camera(load_config()).pixel_rays
    rng = np.random.default_rng(0)
    n = np.array([0.0, -0.5, -1.0]) / np.linalg.norm([0.0, -0.5, -1.0])  # a floor-like plane seen obliquely
    for d0, sigma_of_z in ((1.2, lambda z: 0.002 + 0.0 * z), (2.0, lambda z: 0.0009 * z)):
        z = -d0 / (rays @ n)  # planar depth of the plane n . p + d0 = 0
        z = np.where((z > 0.5) & (z < 3.0), z, np.nan)
        noisy = np.round((z + sigma_of_z(z) * rng.standard_normal(z.shape)) * 1e3) * 1e-3  # 1 mm quantisation
        for b in ray_noise(rays * noisy[..., None]):
            if b["patches"] >= 30:
                expected = sigma_of_z((b["lo"] + b["hi"]) / 2) * 1e3
                assert b["depth_sigma_mm"] == pytest.approx(expected, rel=0.12), b


def test_the_simulated_noise_is_pessimistic_and_the_preset_matches_the_real_sensor(recording, rays):
    from palletrack.config import load_config
    from palletrack.record.noise import model_sigma, ray_noise

    preset = Path(__file__).resolve().parents[1] / "src" / "palletrack" / "configs" / "k4a-noise.yaml"
    bins = ray_noise(recording[1][0].points(rays))
    assert [b["lo"] for b in bins] == [0.5, 1.0, 1.5, 2.0]
    default, matched = load_config().sim.camera, load_config(preset).sim.camera
    assert matched.nfov_mask and not default.nfov_mask
    for b in bins:
        z = (b["lo"] + b["hi"]) / 2
        assert model_sigma(default, z) * 1e3 > 1.5 * b["depth_sigma_mm"], b  # the default: 1.7x-3.8x too noisy
        assert model_sigma(matched, z) * 1e3 == pytest.approx(b["depth_sigma_mm"], rel=0.2), b


def test_the_nfov_hexagon_bounds_the_real_valid_pixels(recording, rays):
    pytest.importorskip("mujoco", reason="the hexagon lives in palletrack.sim")
    from palletrack.sim.camera import in_nfov_hexagon

    d = recording[1][0].depth_mm
    ok = np.isfinite(rays[..., 0])
    inside = np.zeros(d.shape, dtype=bool)
    inside[ok] = in_nfov_hexagon(rays[ok])
    valid = (d > 0) & ok
    assert np.mean(inside[valid]) > 0.998  # the valid pixels lie inside it
    assert np.mean(d[ok & ~inside] == 0) > 0.995  # and what lies outside is invalid
    assert 0.15 < 1 - inside.mean() < 0.25  # it removes the corners: 23.5 % of this frame is zero


@pytest.mark.slow
def test_the_simulator_with_the_preset_drops_the_pixels_outside_the_hexagon():
    pytest.importorskip("mujoco", reason="the sim extra is not installed")
    from palletrack.config import load_config
    from palletrack.sim import UnloadEnv
    from palletrack.sim.camera import in_nfov_hexagon

    preset = Path(__file__).resolve().parents[1] / "src" / "palletrack" / "configs" / "k4a-noise.yaml"
    with UnloadEnv(load_config(preset), "flat-carton") as env:
        obs = env.reset()
        valid = np.isfinite(obs.frame.points_C[..., 2])
        inside = in_nfov_hexagon(env.intrinsics.pixel_rays)
    assert not valid[~inside].any() and valid[inside].mean() > 0.5


def test_frames_lists_the_recording_and_writes_the_unprojected_frame_as_ply(recording, rays, tmp_path, capsys):
    from palletrack.cli import main

    ply = tmp_path / "k4a.ply"
    assert main(["frames", str(MKV), "--ply", str(ply)]) == 0
    out = capsys.readouterr().out
    assert "1 frame(s)" in out and "640x576" in out and "valid  76.5 %" in out and "0.165-3.690 m" in out
    header, _, body = ply.read_bytes().partition(b"end_header\n")
    assert header.startswith(b"ply\nformat binary_little_endian 1.0\n")
    n = int(header.split(b"element vertex ")[1].split(b"\n")[0])
    pts = np.frombuffer(body, dtype="<f4").reshape(n, 3)
    d = recording[1][0].depth_mm
    assert n == np.count_nonzero((d > 0) & np.isfinite(rays[..., 0]))
    # planar depth: z is the pixel's millimetres; the table and walls lie on planes (above)
    assert (pts[:, 2].min(), pts[:, 2].max()) == pytest.approx((0.165, 3.690), abs=1e-6)
    with pytest.raises(SystemExit):
        main(["frames"])
    assert main(["frames", str(MKV), "--ply", str(ply), "--frame", "3"]) == 2
    assert "--frame 3: the source has 1 frame(s)" in capsys.readouterr().err


def test_a_camera_info_with_the_factory_lens_unprojects_like_the_mkv_reader(recording, rays):
    """A foreign bag's rational_polynomial CameraInfo goes through deploy's Unprojector
    (fixed-point inverse); the .mkv reader uses the Newton inverse (both of
    palletrack.kinematics.distortion): they must agree."""
    from palletrack.deploy.camera import Unprojector
    from palletrack.kinematics import CameraIntrinsics

    cam = recording[0]
    intr = CameraIntrinsics(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, 0.5, 3.86)
    u = Unprojector(intr, "rational_polynomial", tuple(cam.opencv_dist))
    ok = np.isfinite(rays[..., 0])
    assert np.max(np.abs(u.rays[..., :2][ok] - rays[..., :2][ok])) < 1e-6  # float32 rays
