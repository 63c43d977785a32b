"""The simulator's sensor stream, its ground truth's definitions and its errors that must not hide."""

import math

import mujoco
import numpy as np
import pytest

from palletrack.config import load_config
from palletrack.control import ForkCommand, Phase
from palletrack.kinematics import se3
from palletrack.sim import MissingName, Physics, UnloadEnv
from palletrack.sim.camera import DepthCamera
from palletrack.sim.model import Scene, build_scene
from palletrack.sim.names import require_id

HOLD = ForkCommand.hold(0.0, Phase.LOWERING)


@pytest.fixture(scope="module")
def scene():
    return build_scene(load_config(overrides=["sim.load.kind=none", "camera.rate_hz=10"]))


# --- errors that must not hide ---------------------------------------------------------
def test_a_missing_mujoco_name_fails_with_the_name(scene):
    assert require_id(scene.model, mujoco.mjtObj.mjOBJ_SITE, "fork") >= 0
    with pytest.raises(MissingName, match="no site named 'frok'"):
        require_id(scene.model, mujoco.mjtObj.mjOBJ_SITE, "frok")
    # the physics wrapper looks every name up when it is built: a model without the fork
    # site is refused there, not read at index -1 (the last site) later
    xml = scene.xml.replace('<site name="fork"', '<site name="heel"')
    broken = Scene(xml=xml, model=mujoco.MjModel.from_xml_string(xml), layout=scene.layout, cfg=scene.cfg,
                   kin=scene.kin)
    with pytest.raises(MissingName, match="no site named 'fork'"):
        Physics(broken)


@pytest.fixture
def no_gl(monkeypatch):
    """No GL context can be made (the camera's memory of a failure is restored afterwards)."""
    import palletrack.sim.camera as camera_module

    def fail(*args, **kwargs):
        raise RuntimeError("Cannot initialize a EGL device display.")

    monkeypatch.setattr(camera_module, "_gl_failure", None)
    monkeypatch.setattr(mujoco, "Renderer", fail)


def test_camera_fallback_to_ray_casting_says_why(scene, no_gl):
    ph = Physics(scene)
    intr = _intrinsics(scene)
    cam = DepthCamera(ph.model, ph.data, intr, backend="auto")
    assert cam.backend == "raycast"
    assert "no OpenGL context" in cam.fallback_reason and "Cannot initialize a EGL device" in cam.fallback_reason
    with pytest.raises(RuntimeError, match="depth renderer unavailable.*EGL device"):
        DepthCamera(ph.model, ph.data, intr, backend="renderer")
    cam.close()
    # the platform cannot change within the process: the next camera does not try again
    # (a second failed GLFW start aborts the process), and says the same
    calls = []
    mujoco.Renderer = lambda *a, **k: calls.append(a)
    cam2 = DepthCamera(ph.model, ph.data, intr, backend="auto")
    assert calls == [] and cam2.fallback_reason == cam.fallback_reason


def test_a_renderer_bug_is_not_taken_for_missing_gl(scene, monkeypatch):
    import palletrack.sim.camera as camera_module

    def too_big(*args, **kwargs):
        raise ValueError("Image width 9999 > framebuffer width 640")

    ph = Physics(scene)
    monkeypatch.setattr(camera_module, "_gl_failure", None)
    monkeypatch.setattr(mujoco, "Renderer", too_big)
    with pytest.raises(ValueError, match="framebuffer"):
        DepthCamera(ph.model, ph.data, _intrinsics(scene), backend="auto")


def test_episode_log_carries_the_camera_backend(no_gl):
    from palletrack.sim import ScriptedController, Segment, run_episode

    env = UnloadEnv(load_config(), "flat-carton", overrides=["camera.rate_hz=10"])
    log = run_episode(env, ScriptedController([Segment(0.1)]), tail_s=0.0)
    env.close()
    assert log.camera_backend == "raycast"
    assert "EGL device" in log.summary()["camera_fallback_reason"]


def _intrinsics(scene):
    from palletrack.kinematics import make_camera

    return make_camera(scene.cfg)


# --- ground truth ------------------------------------------------------------------------
def test_truth_relates_the_pallet_to_the_fork_as_kinematics_defines_it():
    # the fork tilted 5 deg; the pallet set 0.3 m above the carry position, yawed 40 deg,
    # rolled 2 deg and pitched 3 deg in the fork's frame (the truck is backed off so that
    # nothing touches it): the truth must give the pitch and roll of that pose and its height
    env = UnloadEnv(load_config(), "flat-carton", overrides=["sim.load.kind=none", "sim.initial.tilt_deg=5"],
                    camera=False)
    env.reset()
    ph = env.physics
    ph.set_chassis_x(-3.0)
    R_fork_pallet = se3.rot_z(math.radians(40)) @ se3.rot_x(math.radians(2)) @ se3.rot_y(math.radians(3))
    T_fork_pallet = env.scene.layout.T_fork_pallet0 @ se3.translation(0.0, 0.0, 0.3) @ R_fork_pallet
    ph.place_pallet(ph.T_W_site("fork") @ T_fork_pallet)
    truth = env.truth_meter.measure(0.0)
    assert truth.relative_tilt == pytest.approx(se3.pitch(R_fork_pallet), abs=1e-9)
    assert truth.relative_roll == pytest.approx(se3.roll(R_fork_pallet), abs=1e-9)
    # 0.3 m along the tilted fork's z: 0.3 cos(tilt) along z of o (the servo holds ~5 deg)
    assert math.degrees(truth.tilt) == pytest.approx(5.0, abs=0.05)
    assert truth.height_offset == pytest.approx(0.3 * math.cos(truth.tilt), abs=1e-9)
    env.close()


def test_true_height_offset_is_zero_while_carried():
    env = UnloadEnv(load_config(), "paper-truck-3", camera=False)
    obs = env.reset()
    for _ in range(25):
        obs = env.step(HOLD)
    # the pallet rests on the tines where it was built (settling on soft contacts: < 1 mm)
    assert abs(obs.truth.height_offset) < 1e-3
    assert abs(math.degrees(obs.truth.relative_tilt)) < 0.02
    env.close()


# --- the sensor stream --------------------------------------------------------------------
def test_states_carry_the_receive_time_and_the_truck_clock_frames_their_capture_time():
    env = UnloadEnv(load_config(), "flat-carton", overrides=["camera.rate_hz=10"], camera_backend="raycast")
    obs = env.reset()
    frames = [obs.frame]
    for _ in range(20):
        obs = env.step(HOLD)
        assert obs.state.stamp == pytest.approx(obs.t, abs=1e-12)
        assert obs.state.truck_stamp == pytest.approx(obs.t, abs=1e-12)
        if obs.frame is not None:
            frames.append(obs.frame)
    assert [f.seq for f in frames] == [0, 1, 2, 3, 4]
    np.testing.assert_allclose([f.stamp for f in frames], [0.0, 0.1, 0.2, 0.3, 0.4], atol=1e-9)
    assert all(f.sensor == "camera" and f.points_C.shape == (576, 640, 3) for f in frames)
    env.close()
