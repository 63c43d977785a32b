import os
import subprocess
import sys
import tempfile

import pytest

from palletrack.cli import main
from palletrack.config import ConfigError


def test_kinematics_self_check_reports_table(capsys):
    assert main(["kinematics"]) == 0
    out = capsys.readouterr().out
    assert "dz_cam/dh" in out and out.strip().endswith("OK")


def test_kinematics_flags_a_camera_that_cannot_see_the_pallet(capsys):
    # pointing the camera straight forward: the pallet below it is out of view
    assert main(["kinematics", "--set", "truck.camera_mount.pitch_down_deg=0"]) == 1
    assert "not in view" in capsys.readouterr().out


def test_bad_config_exits_2_with_key_path():
    proc = subprocess.run(
        [sys.executable, "-m", "palletrack.cli", "config", "--set", "truck.tilt_range_deg=[3,1]"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "truck.tilt_range_deg: lower bound must be < upper bound" in proc.stderr
    assert "Traceback" not in proc.stderr


# --- errors in simulate/reproduce: expected ones on one line, bugs as tracebacks ---------


@pytest.fixture
def no_runs(monkeypatch):
    """Fail the test if a simulation would start."""
    import palletrack.experiments.runner as runner

    def must_not_run(*args, **kwargs):
        raise AssertionError("a simulation started")

    monkeypatch.setattr(runner, "run_scenario", must_not_run)
    monkeypatch.setattr(runner, "reproduce", must_not_run)


@pytest.mark.parametrize(
    "argv, unknown",
    [
        (["simulate", "paper-sim-9", "--no-progress"], "'paper-sim-9'"),
        (["reproduce", "--scenarios", "paper-sim-1", "papr-sim-2", "--no-progress"], "'papr-sim-2'"),
    ],
)
def test_unknown_scenario_is_reported_before_any_run(no_runs, capsys, argv, unknown):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"palletrack: unknown scenario {unknown}; known: paper-sim-1, ")
    assert "\n" not in err


def test_a_bad_override_for_a_later_scenario_is_reported_before_any_run(no_runs, capsys):
    argv = ["reproduce", "--scenarios", "paper-sim-1", "paper-sim-3", "--set", "sim.bogus=1", "--no-progress"]
    assert main(argv) == 2
    assert "sim.bogus: unknown key" in capsys.readouterr().err


def _raise_in_run(monkeypatch, exc: BaseException):
    import palletrack.experiments.runner as runner

    def run(*args, **kwargs):
        raise exc

    monkeypatch.setattr(runner, "run_scenario", run)


def test_a_key_error_inside_a_run_is_a_bug_and_surfaces(monkeypatch, capsys):
    _raise_in_run(monkeypatch, KeyError("relative_tilt"))
    with pytest.raises(KeyError, match="relative_tilt"):
        main(["simulate", "paper-sim-1", "--no-progress"])
    assert "unknown scenario" not in capsys.readouterr().err


def test_a_config_error_inside_a_run_is_one_clean_message(monkeypatch, capsys):
    _raise_in_run(monkeypatch, ConfigError(["sim.physics_hz: camera period is not a whole number of steps"]))
    assert main(["simulate", "paper-sim-1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == "palletrack: invalid configuration:\n  sim.physics_hz: camera period is not a whole number of steps\n"


def test_a_diverged_simulation_is_one_line_and_exit_1(monkeypatch, capsys):
    from palletrack.sim import SimulationDiverged

    _raise_in_run(monkeypatch, SimulationDiverged("qacc is NaN at t = 1.23 s"))
    assert main(["simulate", "paper-sim-1", "--no-progress"]) == 1
    assert capsys.readouterr().err == "palletrack: simulation diverged: qacc is NaN at t = 1.23 s\n"


def test_a_bug_inside_a_run_prints_a_real_traceback():
    """From the shell: a bug (here a scenario object without the fields the runner reads,
    registered under a name the CLI knows) ends in Python's traceback, not a halt message."""
    code = (
        "import sys\n"
        "from palletrack.sim import scenarios\n"
        "scenarios.SCENARIOS['broken'] = object()\n"
        "from palletrack.cli import main\n"
        "sys.exit(main(['simulate', 'broken', '--no-progress', '--out', sys.argv[1]]))\n"
    )
    with tempfile.TemporaryDirectory() as out:
        proc = subprocess.run([sys.executable, "-c", code, out], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Traceback (most recent call last)" in proc.stderr
    assert "unknown scenario" not in proc.stderr


def test_simulate_leaves_the_gl_backend_to_the_simulator():
    """The CLI's check for the [sim] extra must not import mujoco before ``palletrack.sim``
    sets ``MUJOCO_GL=egl``: imported first, mujoco picks GLFW, which fails headless, and the
    camera falls back to ray casting (several times slower)."""
    code = (
        "import sys\n"
        "import palletrack.experiments.runner as runner\n"
        "def run(*args, **kwargs):\n"
        "    import mujoco\n"
        "    print(mujoco.GLContext.__module__)\n"
        "    sys.exit(0)\n"
        "runner.run_scenario = run\n"
        "from palletrack.cli import main\n"
        "main(['simulate', 'paper-sim-1', '--no-progress'])\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "mujoco.egl"
