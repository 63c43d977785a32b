"""MuJoCo dynamics simulator of the unloading scene (a thin adapter around the pure core).

Importing this package selects headless EGL rendering (``MUJOCO_GL=egl``) unless the
environment already says otherwise or MuJoCo was imported before (:mod:`.gl`); without GL
the camera falls back to ray casting and says why.

Entry points::

    from palletrack.config import load_config
    from palletrack.sim import UnloadEnv, run_episode, scenario_names

    env = UnloadEnv(load_config(), "paper-sim-1")      # scenario overrides applied
    log = run_episode(env, controller)                  # controller.step(t, state, frame)
    log.drag_m, log.truth["relative_tilt"], log.state_tilt, ...
"""

from . import gl  # noqa: F401  (first: it picks MUJOCO_GL before mujoco is imported)
from .camera import DepthCamera  # noqa: E402
from .env import Observation, UnloadEnv, make_env  # noqa: E402
from .episode import Controller, EpisodeLog, NullRecorder, Recorder, run_episode  # noqa: E402
from .model import Scene, build_scene  # noqa: E402
from .names import MissingName  # noqa: E402
from .physics import ContactSummary, Physics, SimulationDiverged  # noqa: E402
from .scenarios import SCENARIOS, Scenario, get_scenario, register, scenario_config, scenario_names  # noqa: E402
from .scripted import ScriptedController, Segment  # noqa: E402
from .truth import GroundTruth  # noqa: E402

__all__ = [
    "Controller",
    "ContactSummary",
    "DepthCamera",
    "EpisodeLog",
    "GroundTruth",
    "MissingName",
    "NullRecorder",
    "Observation",
    "Physics",
    "Recorder",
    "SCENARIOS",
    "Scenario",
    "Scene",
    "ScriptedController",
    "Segment",
    "SimulationDiverged",
    "UnloadEnv",
    "build_scene",
    "get_scenario",
    "make_env",
    "register",
    "run_episode",
    "scenario_config",
    "scenario_names",
]
