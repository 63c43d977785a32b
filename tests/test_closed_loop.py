"""End to end: the controller drives the MuJoCo simulator through the paper's Cases 1 and 2.

Outcomes come from the physics: nothing here scripts them. Tolerances:
- drag < 5 mm is the definition of "not dragged" (issue 5);
- the fork must end within 0.5 deg of the bed's final pitch: the controller stops re-aiming
  inside the 0.25 deg threshold, plus the hydraulics' dead band and lag;
- the estimate's RMS error vs truth below 0.1 deg: the tracker is specified to 0.05 deg at
  2 mm noise in clean synthetic frames; the simulated camera adds 0.1 % of depth.
"""

import json
import math
import subprocess
import sys

import pytest

from palletrack.config import load_config
from palletrack.experiments.runner import run_scenario

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def case1():
    return run_scenario(load_config(), "paper-sim-1")


def test_case1_proposed_completes_without_drag_and_aligns_to_the_bed(case1):
    rec, log = case1.record, case1.log
    assert rec.outcome == "completed", rec.halt_reason
    bed_final = log.final_truth.surface_pitch
    assert math.degrees(bed_final) == pytest.approx(-4.0, abs=0.3)  # the bed sank 3 -> 4 deg "up"
    assert abs(log.final_truth.tilt - bed_final) < math.radians(0.5)
    assert abs(rec.final_true_relative_tilt_deg) < 0.25
    assert rec.tilt_error_rms_deg < 0.1
    # it released the switch before withdrawing, and withdrew only when parallel
    t_off = next(t for t, e in rec.events if e.startswith("limit switch off"))
    t_w = log.withdraw_start_s
    assert t_w >= t_off
    i_w = int((log.t >= t_w).argmax())
    assert abs(log.truth["relative_tilt"][i_w]) < math.radians(0.35)
    # the tines slid out without bearing on the pallet (measured: 0.0 N while inside)
    sliding_out = (log.t >= t_w) & (log.truth["tip_clearance"] < 0)
    assert sliding_out.any() and log.truth["tine_pallet_force"][sliding_out].max() < 1.0


def test_case2_no_control_halts_with_the_switch_on():
    r = run_scenario(load_config(), "paper-sim-2")
    assert r.record.outcome == "halted"
    assert "limit switch still on" in r.record.halt_reason
    log = r.log
    assert log.withdraw_start_s is None  # it never tried to pull out
    assert log.truck_travel_m < 1e-3
    assert abs(log.final_truth.tilt) < math.radians(0.3)  # the tilt was never moved
    assert log.final_truth.limit_switch  # the pallet still bears on the heel
    assert log.final_truth.tip_clearance < -0.9  # the tines are still in the pallet


def simulate_cli(out, scenario, *sets):
    """``palletrack simulate SCENARIO --set ...`` in a subprocess; its output and results.json."""
    argv = [sys.executable, "-m", "palletrack.cli", "simulate", scenario, "--out", str(out), "--no-progress"]
    for s in sets:
        argv += ["--set", s]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc, json.loads((out / "results.json").read_text())


def test_simulate_cli_writes_record_config_and_plot(tmp_path):
    out = tmp_path / "run"
    proc, records = simulate_cli(out, "paper-sim-2", "controller.stall_timeout_s=2.0")
    assert [r["scenario"] for r in records] == ["paper-sim-2"]
    assert records[0]["outcome"] == "halted"
    # which camera backend ran is on the record, and why if it fell back to ray casting
    assert records[0]["camera_backend"] in ("renderer", "raycast")
    assert (records[0]["camera_fallback_reason"] is None) == (records[0]["camera_backend"] == "renderer")
    assert (out / "paper-sim-2_none.png").stat().st_size > 10_000
    assert "stall_timeout_s: 2.0" in (out / "paper-sim-2_none.config.yaml").read_text()
    assert "paper-sim-2" in proc.stdout and "halted" in proc.stdout


def test_unknown_scenario_is_a_clear_error():
    proc = subprocess.run([sys.executable, "-m", "palletrack.cli", "simulate", "no-such-case", "--no-progress"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "no-such-case" in proc.stderr and "Traceback" not in proc.stderr


# The paper's other outcomes (issue 5, "What the results must show"): Case 3 completes
# without drag; Case 4 releases the switch with the cage on the tips and drags; all four
# real-truck conditions complete without drag with the estimate converged below 0.25 deg.
@pytest.mark.parametrize(
    "name, outcome",
    [("paper-sim-3", "completed"), ("paper-sim-4", "dragged")]
    + [(f"paper-truck-{i}", "completed") for i in range(1, 5)],
)
def test_paper_outcomes(name, outcome):
    r = run_scenario(load_config(), name)
    rec = r.record
    assert rec.outcome == outcome, (rec.halt_reason, rec.drag_mm)
    final = r.log.final_truth
    if outcome == "completed":
        # the tips really are out, by about the controller's clear_margin_m (0.1 m) plus the
        # drive's run-out after DONE (measured 0.13-0.14 m)
        assert 0.05 < rec.final_tip_clearance_m < 0.2
        assert abs(rec.final_estimated_relative_tilt_deg) < 0.25
        assert abs(rec.final_true_relative_tilt_deg) < 0.25
        # the fork ends parallel to the surface, whichever way it slopes
        assert abs(final.tilt - final.surface_pitch) < math.radians(0.5)
    else:
        # the switch opened while the tips still carried the load, and it withdrew anyway
        assert r.log.withdraw_start_s is not None
        assert rec.drag_mm > 50.0


def test_odometry_over_reporting_by_half_is_not_completed(tmp_path):
    """Issue 8: with odometry reporting 1.5x the travel, the controller of the time said DONE
    with the tines 0.26 m inside the pallet (after 0.80 m of true travel), and the run was
    'completed'. The physics decides now: either the controller stops it, or it is unsafe."""
    _, (rec,) = simulate_cli(tmp_path / "run", "paper-truck-1", "sim.sensors.odometry_slip_fraction=-0.5")
    assert rec["final_tip_clearance_m"] < 0.0  # the tines are still in the pallet
    if rec["final_phase"] == "done":
        assert rec["outcome"] == "unsafe"
        assert "inside the pallet" in rec["outcome_reason"]
    else:
        assert rec["outcome"] == "halted", rec
        # it stopped before the odometry could claim the tips were out (1.16 m / 1.5 of true travel)
        assert rec["truck_travel_m"] < 1.16 / 1.5 - 0.05
