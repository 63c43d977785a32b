"""Closed loop on a tall load (issue 14): the mast camera alone, a 1.8 m carton stack.

The outcome comes from the physics (the simulator's truth): it completes, or halts with a
reason; it never drags. By default the mast camera alone does not start on a load this tall
(a lean would go unseen: tests/test_track_closed_loop_multi.py); with the rule off
(``tracker.load_check_required_above_m: null``) it tracks the fit of pallet and load.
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


def test_by_default_the_mast_camera_alone_does_not_start_on_a_1_8_m_stack():
    rec = run_scenario(load_config(), "tall-carton-1.8").record
    assert rec.outcome == "halted" and "tracking could not start" in rec.halt_reason, (rec.outcome, rec.halt_reason)
    assert "over tracker.load_check_required_above_m = 1.00 m" in rec.halt_reason
    assert rec.drag_mm < 0.5 and rec.unload_time_s is None  # never unloaded


def test_mast_camera_alone_on_a_1_8_m_stack_completes_or_halts_with_a_reason_never_drags():
    rec = run_scenario(load_config(), "tall-carton-1.8", extra_overrides=["tracker.load_check_required_above_m=null"]).record
    assert rec.outcome in ("completed", "halted"), (rec.outcome, rec.halt_reason)
    if rec.outcome == "halted":
        assert rec.halt_reason
    assert rec.drag_mm < 5.0
