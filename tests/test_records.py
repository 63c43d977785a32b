import json
import math

import numpy as np
import pytest

from palletrack.experiments import RunRecord, Trace, classify, drag_during, results_table


def make_trace(n=100, moved_after=None, move=0.0):
    t = np.arange(n) * 0.02
    phase = ["lowering"] * 50 + ["withdrawing"] * (n - 50)
    pallet = np.zeros((n, 2))
    if moved_after is not None:
        sel = t > moved_after
        pallet[sel, 0] = np.linspace(0, move, sel.sum())
    z = np.zeros(n)
    return Trace(t=t, phase=phase, fork_height=z, tilt=z, tilt_reference=z, limit_switch=np.zeros(n, bool),
                 lift_command=z, drive_command=z, est_relative_tilt=z, est_height_offset=z, est_valid=z,
                 est_elapsed=z, true_relative_tilt=z, true_fork_tilt=z, pallet_surface_xy=pallet,
                 pallet_displacement=z, surface_pitch=z)


def test_drag_counts_only_motion_during_withdrawal():
    tr = make_trace(moved_after=1.2, move=0.012)  # moves 12 mm after withdrawal started at t=1.0
    assert tr.phase_start("withdrawing") == pytest.approx(1.0)
    assert drag_during(tr, tr.phase_start("withdrawing")) == pytest.approx(0.012)
    tr2 = make_trace()
    tr2.pallet_surface_xy[:50, 1] = -0.03  # settling while lowering is not drag
    tr2.pallet_surface_xy[50:, 1] = -0.03
    assert drag_during(tr2, tr2.phase_start("withdrawing")) == 0.0
    assert drag_during(tr2, None) == 0.0


@pytest.mark.parametrize(
    "phase, drag, expected",
    [("done", 0.001, "completed"), ("done", 0.0051, "dragged"), ("halted", 0.0, "halted"),
     ("halted", 0.02, "dragged"), ("lowering", 0.0, "halted")],
)
def test_classify(phase, drag, expected):
    assert classify(phase, drag) == expected


def test_record_json_has_the_stable_keys_and_no_nan():
    rec = RunRecord(scenario="paper-sim-1", controller="proposed", outcome="completed", halt_reason=None,
                    drag_mm=0.3, final_fork_tilt_deg=-4.0, final_true_relative_tilt_deg=0.1,
                    final_estimated_relative_tilt_deg=0.12, tilt_error_rms_deg=0.02, tracking_rate_hz=10.0,
                    unload_time_s=20.0, seed=1, surface_final_deg=float("nan"), events=[(1.0, "lowering")])
    d = json.loads(json.dumps(rec.to_json(), allow_nan=False))
    for key in ["scenario", "controller", "outcome", "halt_reason", "drag_mm", "final_fork_tilt_deg",
                "final_true_relative_tilt_deg", "final_estimated_relative_tilt_deg", "tilt_error_rms_deg",
                "tracking_rate_hz", "unload_time_s", "seed"]:
        assert key in d
    assert d["surface_final_deg"] is None
    assert d["events"] == [{"t": 1.0, "event": "lowering"}]
    table = results_table([rec])
    assert "paper-sim-1" in table and "completed" in table
