"""Closed loop on a tall load (issue 14): the mast camera alone, a 1.8 m carton stack.

The outcome comes from the physics (the simulator's truth): it completes, or halts with a
reason; it never drags. (Two sensors in the closed loop need the controller's tracking loop
to take several sensors' frames: not there yet, see docs/tracker.md.)
"""

import pytest

from palletrack.config import load_config
from palletrack.experiments.runner import run_scenario
from palletrack.sim import scenario_config

pytestmark = pytest.mark.slow


def test_tall_scenarios_are_registered_with_their_load_heights():
    for h in (1.2, 1.5, 1.8):
        cfg = scenario_config(load_config(), f"tall-carton-{h:g}")
        assert cfg.sim.load.kind == "carton" and cfg.sim.load.carton.size_m[2] == h


def test_mast_camera_alone_on_a_1_8_m_stack_completes_or_halts_with_a_reason_never_drags():
    rec = run_scenario(load_config(), "tall-carton-1.8").record
    assert rec.outcome in ("completed", "halted"), (rec.outcome, rec.halt_reason)
    if rec.outcome == "halted":
        assert rec.halt_reason
    assert rec.drag_mm < 5.0
