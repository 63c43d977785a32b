import os
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent))  # fake_truck
# MuJoCo reads MUJOCO_GL once, at its first import: whichever test module imports mujoco
# first, it renders headless (palletrack.sim would choose the same, but only if it came first)
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session")
def cfg():
    """The built-in default config."""
    from palletrack.config import load_config

    return load_config()


@pytest.fixture(scope="session")
def kin(cfg):
    """Kinematics of the default truck (test_kinematics pins its own geometry)."""
    from palletrack.kinematics import make_kinematics

    return make_kinematics(cfg)
