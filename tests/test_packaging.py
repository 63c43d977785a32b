"""Packaging: the core installs and runs without the optional extras.

``pip install .`` gives the core (config, kinematics, tracking, control, link, and the
numpy synthetic camera) on numpy, scipy, small-gicp, pydantic and pyyaml alone; MuJoCo
(``[sim]``), matplotlib (``[plots]``) and tqdm (progress bars, with ``[sim]``) are extras.
The subprocess tests below block those packages with a meta-path finder, so they measure
what a truck computer without them would see, even though this venv has them installed.
"""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCKED = ("mujoco", "matplotlib", "tqdm")
CORE_DEPENDENCIES = {"numpy", "scipy", "small-gicp", "pydantic", "pyyaml"}
CORE_PACKAGES = ("config", "kinematics", "tracking", "control", "link", "synthetic")

# Put in front of every subprocess below: any import of a blocked package fails as if it
# were not installed.
BLOCKER = textwrap.dedent(
    f"""
    import sys
    from importlib.abc import MetaPathFinder

    BLOCKED = {BLOCKED!r}

    class Block(MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in BLOCKED:
                raise ModuleNotFoundError(f"No module named {{name!r}} (blocked by the test)", name=name)
            return None

    sys.meta_path.insert(0, Block())
    """
)


def run_blocked(body: str) -> subprocess.CompletedProcess:
    code = BLOCKER + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)


def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _name(requirement: str) -> str:
    return re.split(r"[=<>!~;\[ ]", requirement, maxsplit=1)[0].strip().lower()


def test_core_dependencies_are_the_lean_set_and_every_pin_is_exact():
    project = pyproject()["project"]
    assert {_name(r) for r in project["dependencies"]} == CORE_DEPENDENCIES
    assert project["requires-python"] == ">=3.11"
    every = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        every += extra
    unpinned = [r for r in every if "==" not in r]
    assert not unpinned, f"requirements without an exact pin: {unpinned}"


def test_the_blocker_really_blocks():
    proc = run_blocked(
        """
        try:
            import palletrack.sim
        except ModuleNotFoundError as exc:
            print("blocked:", exc.name)
        """
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "blocked: mujoco"


def test_every_core_module_imports_without_the_extras():
    """Every module of the core packages, not only their ``__init__``: a module-level
    ``import matplotlib`` anywhere in them would fail here."""
    proc = run_blocked(
        f"""
        import importlib, pkgutil
        import palletrack
        core = ["palletrack." + name for name in {CORE_PACKAGES!r}]
        names = []
        for pkg_name in core:
            pkg = importlib.import_module(pkg_name)
            names.append(pkg_name)
            for info in pkgutil.walk_packages(getattr(pkg, "__path__", []), pkg_name + "."):
                importlib.import_module(info.name)
                names.append(info.name)
        leaked = sorted(m for m in sys.modules if m.partition(".")[0] in BLOCKED)
        assert not leaked, leaked
        print(len(names))
        """
    )
    assert proc.returncode == 0, proc.stderr
    src = ROOT / "src" / "palletrack"
    files = [f for pkg in CORE_PACKAGES for f in (src / pkg).rglob("*.py")]
    assert int(proc.stdout.strip()) == len(files)  # every module file was imported


def test_one_tracker_update_on_a_synthetic_frame_without_the_extras():
    proc = run_blocked(
        """
        import math
        from palletrack.config import load_config
        from palletrack.control.controller import make_controller
        from palletrack.kinematics import make_kinematics
        from palletrack.synthetic import DepthNoise, displaced_case, make_synthetic_camera, pallet_model
        from palletrack.tracking import make_tracker

        cfg = load_config()
        kin = make_kinematics(cfg)
        p = cfg.pallet
        model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="carton")
        camera = make_synthetic_camera(cfg, DepthNoise(sigma_m=0.002), seed=3)
        first, frame = displaced_case(kin, camera, model, p.height_m, descent=0.1,
                                      relative_pitch=math.radians(1.5), height_offset=0.02)
        tracker = make_tracker(cfg)
        tracker.start(first.points_C, first.state)
        est = tracker.update(frame.points_C, frame.state)
        assert est.valid, est.reason
        err_deg = math.degrees(est.relative_tilt - frame.truth.relative_tilt)
        err_mm = 1e3 * (est.height_offset - frame.truth.height_offset)
        make_controller(cfg, "proposed", tracker=make_tracker(cfg))  # builds without the simulator
        leaked = sorted(m for m in sys.modules if m.partition(".")[0] in BLOCKED)
        assert not leaked, leaked
        print(f"{err_deg:.6f} {err_mm:.6f}")
        """
    )
    assert proc.returncode == 0, proc.stderr
    err_deg, err_mm = map(float, proc.stdout.split())
    assert abs(err_deg) <= 0.05 and abs(err_mm) <= 1.5  # the tracker's sigma = 2 mm tolerance


@pytest.mark.parametrize("argv", [["--help"], ["config"], ["kinematics"], ["scenarios", "--help"]])
def test_cli_commands_of_the_core_run_without_the_extras(argv):
    proc = run_blocked(
        f"""
        from palletrack.cli import main
        try:
            code = main({argv!r})
        except SystemExit as exc:  # argparse's --help
            code = exc.code
        sys.exit(code)
        """
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip()


@pytest.mark.parametrize("argv", [["simulate", "paper-sim-1"], ["reproduce"], ["scenarios"]])
def test_simulator_commands_say_which_extra_is_missing(argv):
    proc = run_blocked(
        f"""
        from palletrack.cli import main
        sys.exit(main({argv!r}))
        """
    )
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    line = proc.stderr.strip()
    assert "\n" not in line, line
    assert "mujoco" in line and "palletrack[sim" in line, line
