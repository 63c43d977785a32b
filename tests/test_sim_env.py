"""The simulator's plumbing: kinematics agreement, camera, rates, noise, scenarios, errors."""

import math

import numpy as np
import pytest

from palletrack.config import ConfigError, load_config
from palletrack.control import ForkCommand, Phase
from palletrack.kinematics import se3
from palletrack.sim import (
    SimulationDiverged,
    UnloadEnv,
    get_scenario,
    scenario_config,
    scenario_names,
)
from palletrack.sim.camera import available_backend
from palletrack.sim.suspension import bed_spring, gravity_torque

DEG = math.radians(1.0)


def cmd(v=0.0, tilt=0.0, drive=0.0):
    return ForkCommand(lift_velocity=v, tilt_reference=tilt, drive_velocity=drive, phase=Phase.LOWERING)


# --------------------------------------------------------------------------------------
def test_simulated_camera_and_fork_sit_where_the_kinematics_say():
    # a flat floor on the ground so that lowering crosses the mast breakpoint (0.2 m), where
    # the inner mast's coupling switches segment; tilt and drive move too
    env = UnloadEnv(load_config(), "flat-carton", overrides=["sim.floor.height_m=0.0", "sim.initial.pallet_clearance_m=0.25"])
    obs = env.reset()
    kin, ph = env.kin, env.physics
    worst_cam = worst_fork = worst_rot = 0.0
    heights = []
    for k in range(200):
        obs = env.step(cmd(v=-0.1, tilt=math.radians(-2.0 if k < 100 else 1.0), drive=-0.05))
        st = env.true_state()
        heights.append(st.fork_height)
        for T_sim, T_kin in ((ph.T_o_rgbd(), kin.T_o_rgbd(st)), (ph.T_o_fork(), kin.T_o_fork(st))):
            worst_rot = max(worst_rot, se3.rotation_angle(se3.invert(T_sim) @ T_kin))
        worst_cam = max(worst_cam, np.linalg.norm(ph.T_o_rgbd()[:3, 3] - kin.T_o_rgbd(st)[:3, 3]))
        worst_fork = max(worst_fork, np.linalg.norm(ph.T_o_fork()[:3, 3] - kin.T_o_fork(st)[:3, 3]))
    assert min(heights) < kin.geometry.mast.breakpoint < max(heights)
    # the fork is rigid on its joints: exact; the camera follows the fork through a soft
    # equality constraint (solref 5 ms) that switches segment at the breakpoint: < 0.1 mm
    assert worst_fork < 1e-9
    assert worst_cam < 1e-4
    assert math.degrees(worst_rot) < 1e-4  # arccos of a trace: ~1e-6 deg is round-off
    env.close()


@pytest.fixture(scope="module")
def carton_env():
    env = UnloadEnv(load_config(), "flat-carton", overrides=["camera.rate_hz=10"])
    obs = env.reset()
    yield env, obs
    env.close()


def _carton_top_points(env, cloud, margin=0.03):
    """Pixels of the cloud (mapped to o by the kinematics) that fall on the carton's top face:
    their points in the pallet frame and their flat pixel indices."""
    st = env.true_state()
    points_o = se3.transform_points(env.kin.T_o_rgbd(st), cloud.reshape(-1, 3).astype(np.float64))
    T_o_P = env.physics.T_o_pallet()
    points_P = se3.transform_points(se3.invert(T_o_P), points_o)
    sx, sy, sz = env.cfg.sim.load.carton.size_m
    inside = (np.abs(points_P[:, 0]) < sx / 2 - margin) & (np.abs(points_P[:, 1]) < sy / 2 - margin)
    near = np.abs(points_P[:, 2] - sz) < 0.05
    idx = np.flatnonzero(inside & near)
    return points_P[idx], idx, sz


def test_camera_cloud_of_the_carton_lands_where_the_kinematics_say(carton_env):
    env, obs = carton_env
    assert obs.frame.points_C.shape == (576, 640, 3) and obs.frame.points_C.dtype == np.float32
    # noise-free first: the carton's top face at its true height to 0.1 mm
    clean = env.camera.cloud(None)
    p, _, top = _carton_top_points(env, clean)
    assert len(p) > 20000
    assert np.max(np.abs(p[:, 2] - top)) < 1e-4
    # the face's extent in the cloud matches the box (edges: one pixel is ~3 mm here)
    p_all, _, _ = _carton_top_points(env, clean, margin=-0.02)
    sx, sy, _ = env.cfg.sim.load.carton.size_m
    assert np.max(np.abs(p_all[:, 0])) == pytest.approx(sx / 2, abs=0.005)
    assert np.max(np.abs(p_all[:, 1])) == pytest.approx(sy / 2, abs=0.005)
    # dropouts and the far background are invalid, as NaN
    valid = np.isfinite(obs.frame.points_C[..., 2])
    assert np.all(np.isnan(obs.frame.points_C[~valid]))
    assert 0.001 < 1.0 - valid.mean() < 0.5
    # noisy frame: unbiased, spread as configured. The noise moves a point along its ray by
    # dz * ray (ray with z = 1 in C), so across the face it shows as dz * (ray . n), with
    # sigma(dz) = 1.5 mm + 0.1 % of depth
    p, idx, top = _carton_top_points(env, obs.frame.points_C)
    resid = p[:, 2] - top
    assert abs(np.mean(resid)) < 1e-4  # 20k+ points: the mean of the noise is ~0.01 mm
    c = env.cfg.sim.camera
    depth = obs.frame.points_C.reshape(-1, 3)[idx, 2].astype(np.float64)
    n_C = (se3.invert(env.physics.T_o_rgbd()) @ env.physics.T_o_pallet())[:3, 2]
    rays = env.intrinsics.pixel_rays.reshape(-1, 3)[idx]
    expected = (c.noise_sigma_m + c.noise_sigma_fraction * depth) * np.abs(rays @ n_C)
    ratio = np.std(resid) / np.sqrt(np.mean(expected**2))
    assert ratio == pytest.approx(1.0, abs=0.05), ratio


def test_renderer_and_ray_casting_agree(carton_env):
    env, _ = carton_env
    backend, why = available_backend(env.physics.model, 64, 64)
    if backend != "renderer":
        pytest.skip(f"no OpenGL context here ({why}); ray casting is the only path")
    z_r = env.camera.depth("renderer")
    z_c = env.camera.depth("raycast")
    both = np.isfinite(z_r) & np.isfinite(z_c)
    assert both.mean() > 0.95
    assert np.array_equal(np.isfinite(z_r), np.isfinite(z_c)) or np.mean(np.isfinite(z_r) != np.isfinite(z_c)) < 1e-3
    diff = np.abs(z_r - z_c)[both]
    assert np.median(diff) < 1e-5  # measured: 0.1 um
    assert np.mean(diff > 1e-3) < 2e-3  # only pixels straddling an edge may differ


#: the real Azure Kinect's depth camera (NFOV unbinned, k4a_calibration.json): off-centre
KINECT = ["camera.focal_px=[504.61, 504.73]", "camera.principal_point_px=[332.78, 348.83]"]


def test_a_calibrated_camera_renders_where_its_intrinsics_say():
    """``camera.focal_px`` / ``principal_point_px``: the MJCF camera and the kinematics'
    pinhole are the same camera (the carton's top face lands on itself in o, both backends
    agree), and the principal point really moved (the default camera sees it elsewhere)."""
    env = UnloadEnv(load_config(), "flat-carton", overrides=["camera.rate_hz=10", *KINECT])
    try:
        env.reset()
        assert (env.intrinsics.cx, env.intrinsics.cy, env.intrinsics.fx) == (332.78, 348.83, 504.61)
        z_c = env.camera.depth("raycast")
        p, _, top = _carton_top_points(env, env.camera.cloud(None, "raycast"))
        assert len(p) > 20000 and np.max(np.abs(p[:, 2] - top)) < 1e-4
        backend, _ = available_backend(env.physics.model, 64, 64)
        if backend == "renderer":
            z_r = env.camera.depth("renderer")
            both = np.isfinite(z_r) & np.isfinite(z_c)
            assert both.mean() > 0.95 and np.median(np.abs(z_r - z_c)[both]) < 1e-5
    finally:
        env.close()
    with pytest.raises(ConfigError, match="principal_point_px.*outside the 640x576 image"):
        load_config(overrides=["camera.principal_point_px=[700, 10]"])
    with pytest.raises(ConfigError, match="focal_px"):
        load_config(overrides=["camera.focal_px=[0, 500]"])


def test_sensor_rates_and_frames(carton_env):
    # camera 10 Hz, truck state 50 Hz, control 50 Hz: a frame every 5th step, a state every step
    env, _ = carton_env
    obs = env.reset()
    assert obs.frame is not None and obs.state is not None
    frames = []
    for _ in range(25):
        obs = env.step(cmd())
        assert obs.state is not None and obs.state.stamp == pytest.approx(obs.t)
        frames.append(obs.frame is not None)
        if obs.frame is not None:
            assert obs.frame.stamp == pytest.approx(obs.t)
    assert frames == [False, False, False, False, True] * 5
    assert obs.t == pytest.approx(0.5)


def test_camera_at_30hz_delivers_frames_between_control_steps():
    env = UnloadEnv(load_config(), "flat-carton", overrides=["camera.rate_hz=30"], camera_backend="raycast")
    obs = env.reset()
    stamps = []
    for _ in range(50):
        obs = env.step(cmd())
        if obs.frame is not None:
            stamps.append(obs.frame.stamp)
            assert obs.t - 0.02 < obs.frame.stamp <= obs.t + 1e-12
    assert len(stamps) == 30
    np.testing.assert_allclose(np.diff(stamps), 1 / 30, atol=1e-9)
    env.close()


@pytest.mark.parametrize(
    "override, key",
    [
        ("camera.rate_hz=7", "camera.rate_hz"),
        ("sim.control_hz=7", "sim.control_hz"),
        ("sim.truck_state_hz=45", "sim.truck_state_hz"),
        ("sim.truck_state_hz=100", "sim.truck_state_hz"),
    ],
)
def test_rates_that_do_not_divide_the_physics_step_raise(override, key):
    with pytest.raises(ConfigError) as err:
        cfg = load_config(overrides=[override])
        UnloadEnv(cfg)
    assert key in str(err.value)


def test_truck_state_noise_and_odometry_slip():
    env = UnloadEnv(
        load_config(),
        "flat-carton",
        overrides=["sim.sensors.odometry_slip_fraction=0.1", "sim.sensors.odometry_noise_fraction=0.0"],
    )
    env.reset()
    tilts, heights = [], []
    for _ in range(150):
        obs = env.step(cmd(drive=-0.2))
        tilts.append(obs.state.tilt - obs.truth.tilt)
        heights.append(obs.state.fork_height - obs.truth.fork_height)
    s = env.cfg.sim.sensors
    assert np.std(tilts) == pytest.approx(math.radians(s.tilt_noise_deg), rel=0.25)
    assert np.std(heights) == pytest.approx(s.fork_height_noise_m, rel=0.25)
    assert obs.truth.chassis_x < -0.4  # it did reverse (3 s at 0.2 m/s, minus the drive's lag)
    assert obs.state.odometry == pytest.approx(0.9 * obs.truth.chassis_x, rel=1e-6)
    env.close()


def test_same_seed_same_episode_and_seed_matters():
    def run(seed):
        env = UnloadEnv(load_config(), "paper-sim-3", seed=seed, camera_backend="raycast", overrides=["camera.rate_hz=5"])
        obs = env.reset()
        for _ in range(10):
            obs = env.step(cmd(v=-0.05))
        env.close()
        return obs.state.tilt, obs.truth.T_o_pallet.copy(), env.scene.layout.cabbage_semi_axes

    a, b, c = run(3), run(3), run(4)
    assert a[0] == b[0]
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[2], c[2])


def test_a_diverging_simulation_raises(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warning to MUJOCO_LOG.TXT in the working directory
    env = UnloadEnv(load_config(), "flat-carton", camera=False)
    env.reset()
    env.physics.data.qvel[env.physics._pallet_vadr] = np.nan
    with pytest.raises(SimulationDiverged):
        env.step(cmd())
    env.close()


def test_non_finite_command_raises():
    env = UnloadEnv(load_config(), "flat-carton")
    env.reset()
    with pytest.raises(ValueError):
        env.step(cmd(v=float("nan")))
    env.close()


# --------------------------------------------------------------------------------------
def test_bed_spring_solves_both_equilibria():
    rng = np.random.default_rng(0)
    masses = np.array([800.0, 500, 500, 500])
    coms = rng.uniform(-1, 1, size=(4, 3))
    pc = np.array([-0.6, 0.0, 0.5])
    qa, qb = -3 * DEG, -4 * DEG
    k, qref = bed_spring(qa, qb, masses, coms, 525.0, pc)
    assert k * (qa - qref) == pytest.approx(gravity_torque(qa, masses, coms))
    assert k * (qb - qref) == pytest.approx(
        gravity_torque(qb, np.append(masses, 525.0), np.vstack([coms, pc]))
    )


def test_scenario_registry_has_the_paper_cases():
    names = scenario_names()
    for i in range(1, 5):
        assert f"paper-sim-{i}" in names and f"paper-truck-{i}" in names
    assert [get_scenario(f"paper-sim-{i}").controller for i in range(1, 5)] == ["proposed", "none", "proposed", "none"]
    assert all(get_scenario(f"paper-truck-{i}").controller == "proposed" for i in range(1, 5))
    cfg = scenario_config(load_config(), "paper-sim-1")
    assert cfg.sim.surface.kind == "bed" and cfg.sim.load.kind == "carton" and cfg.sim.surface.direction == "up"
    cfg = scenario_config(load_config(), "paper-sim-3")
    assert cfg.sim.surface.direction == "down" and cfg.sim.load.kind == "cabbage_cage"
    # user overrides win over the scenario's, and are validated like the file
    cfg = scenario_config(load_config(), "paper-sim-3", ["sim.floor.angle_deg=3"])
    assert cfg.sim.floor.angle_deg == 3.0
    with pytest.raises(ConfigError, match="sim.floor.angle_deg"):
        scenario_config(load_config(), "paper-sim-3", ["sim.floor.angle_deg=-1"])
    with pytest.raises(ConfigError, match="sim.bed.angle_with_pallet_deg"):
        scenario_config(load_config(), "paper-sim-1", ["sim.bed.angle_with_pallet_deg=2"])
    with pytest.raises(KeyError, match="paper-sim-1"):
        get_scenario("paper-sim-9")


def test_sim_config_cross_checks_name_their_keys():
    with pytest.raises(ConfigError, match="sim.pallet_model.stringer_width_m"):
        UnloadEnv(load_config(overrides=["sim.pallet_model.stringer_width_m=0.4"]))
    with pytest.raises(ConfigError, match="sim.initial.tilt_deg"):
        UnloadEnv(load_config(overrides=["sim.initial.tilt_deg=9"]))
    with pytest.raises(ConfigError, match="sim.load.kind"):
        load_config(overrides=["sim.load.kind=bricks"])
    with pytest.raises(ConfigError, match="sim.min_settle_s"):
        load_config(overrides=["sim.min_settle_s=9"])
    with pytest.raises(ConfigError, match="sim.bogus: unknown key"):
        load_config(overrides=["sim.bogus=1"])


@pytest.mark.parametrize("name", scenario_names())
def test_every_scenario_builds_settles_and_holds_still(name):
    # the pallet raised above the surface, ready to unload: after settling it rests on the
    # tines (switch on, no touchdown) and stays there for 1 s with the fork held
    env = UnloadEnv(load_config(), name, camera_backend="raycast", overrides=["camera.rate_hz=5"])
    obs = env.reset()
    assert env.settled, f"still moving after {env.settle_time_s} s ({env.settle_residual_speed} m/s)"
    assert obs.truth.limit_switch and not obs.truth.touched_down
    ph = env.physics
    # the pallet's lowest bottom corner sits where sim.initial.pallet_clearance_m put it above
    # the surface, less the lift servo's static droop under the load (a P servo: weight / kp,
    # measured 3-8 mm) and the tilt servo's (0.01-0.04 deg over the pallet: < 1 mm)
    p = env.cfg.pallet
    corners_P = np.array([[sx * p.length_m / 2, sy * p.width_m / 2, -p.height_m] for sx in (-1, 1) for sy in (-1, 1)])
    T_S_P = se3.invert(ph.T_W_surface()) @ ph.T_W_body("pallet")
    clearance = se3.transform_points(T_S_P, corners_P)[:, 2].min()
    droop = obs.truth.fork_height - env.scene.layout.state0.fork_height
    assert -0.01 < droop < 0.0
    assert clearance == pytest.approx(env.cfg.sim.initial.pallet_clearance_m + droop, abs=0.002)
    T0 = se3.invert(ph.T_W_site("fork")) @ ph.T_W_body("pallet")
    for _ in range(50):
        obs = env.step(ForkCommand.hold(env.cfg.sim.initial.tilt_deg * DEG, Phase.IDLE))
    T1 = se3.invert(ph.T_W_site("fork")) @ ph.T_W_body("pallet")
    assert np.linalg.norm(T1[:3, 3] - T0[:3, 3]) < 1e-3
    assert obs.truth.limit_switch and not obs.truth.touched_down
    assert obs.truth.max_penetration < 1e-3
    # (a tall load's top lies inside the mast camera's 0.5 m minimum range: fewer valid pixels)
    assert obs.frame is not None and np.isfinite(obs.frame.points_C[..., 2]).mean() > (0.25 if name.startswith("tall-") else 0.5)
    env.close()


def test_run_episode_with_camera_logs_frames_but_keeps_no_clouds():
    from palletrack.sim import ScriptedController, Segment, run_episode

    seen = []

    class Keep:
        def on_reset(self, env, obs):
            seen.append(("reset", obs.frame is not None))

        def on_step(self, obs, command):
            seen.append(("step", obs.frame is not None))

        def on_end(self, log):
            seen.append(("end", log.end_reason))

    env = UnloadEnv(load_config(), "flat-carton", overrides=["camera.rate_hz=10"], camera_backend="raycast")
    log = run_episode(env, ScriptedController([Segment(1.0, lift_velocity=-0.05)]), max_time_s=5.0, recorder=Keep())
    assert log.duration_s == pytest.approx(1.5)  # 1 s + 0.5 s tail
    assert log.camera_frame.sum() == sum(1 for kind, f in seen if kind == "step" and f) == 16  # t = 0, 0.1, ..., 1.5
    np.testing.assert_allclose(log.camera_stamp[log.camera_frame], np.arange(16) * 0.1, atol=1e-9)
    assert seen[0] == ("reset", True) and seen[-1] == ("end", "done")
    env.close()
