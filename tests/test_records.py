import dataclasses
import json

import numpy as np
import pytest

from palletrack.experiments import DRAG_LIMIT_M, RunRecord, classify, results_table
from palletrack.sim import EpisodeLog, GroundTruth
from palletrack.sim.truth import TRUTH_SERIES


def make_log(n=100, withdraw_at=50, xy=None, chassis_x=None):
    """An episode log of ``n`` rows at 50 Hz, withdrawing from row ``withdraw_at``."""
    t = np.arange(n) * 0.02
    phase = ["lowering"] * withdraw_at + ["withdrawing"] * (n - withdraw_at)
    truth = {k: np.zeros(n) for k in TRUTH_SERIES}
    if chassis_x is not None:
        truth["chassis_x"] = chassis_x
    z, f = np.zeros(n), np.zeros(n, bool)
    final = GroundTruth(**{
        fl.name: (np.eye(4) if fl.name.startswith("T_") else np.zeros(2) if fl.name.endswith("_xy") else 0.0)
        for fl in dataclasses.fields(GroundTruth)
    })
    return EpisodeLog(
        scenario="test", seed=0, t=t, truth=truth, pallet_displacement_xy=np.zeros((n, 2)) if xy is None else xy,
        truth_limit_switch=f, truth_touched_down=f, state_fork_height=z, state_tilt=z, state_reach=z,
        state_odometry=z, state_stamp=t, state_truck_stamp=t, state_limit_switch=f, state_valid=~f,
        camera_frame=f, camera_stamp=z + np.nan, cmd_lift_velocity=z, cmd_tilt_reference=z, cmd_drive_velocity=z,
        cmd_phase=phase, end_reason="done", final_phase=phase[-1], halt_reason=None, duration_s=float(t[-1]),
        touchdown_time_s=None, final_truth=final,
    )


def test_drag_counts_only_motion_during_withdrawal():
    n = 100
    t = np.arange(n) * 0.02
    xy = np.zeros((n, 2))
    sel = t > 1.2
    xy[sel, 0] = np.linspace(0, 0.012, sel.sum())  # moves 12 mm after withdrawal started at t = 1.0
    log = make_log(xy=xy)
    assert log.withdraw_start_s == pytest.approx(1.0)
    assert log.drag_m == pytest.approx(0.012)
    # settling while lowering is not drag: a pallet that slid 30 mm and then stayed put
    xy2 = np.zeros((n, 2))
    xy2[20:, 1] = -0.03
    log2 = make_log(xy=xy2)
    assert log2.drag_m == 0.0
    assert log2.max_displacement_m == 0.0  # truth["pallet_displacement"] is zero in this log
    # no withdrawal: no drag figure at all
    assert make_log(withdraw_at=n).drag_m is None


def test_truck_travel_is_measured_from_where_the_withdrawal_started():
    n = 100
    x = np.concatenate([np.full(50, 0.2), 0.2 - np.linspace(0.0, 0.9, 50)])  # reverses 0.9 m after row 50
    log = make_log(chassis_x=x)
    assert log.truck_travel_m == pytest.approx(0.9)
    assert make_log(withdraw_at=n, chassis_x=x).truck_travel_m == 0.0


@pytest.mark.parametrize(
    "phase, drag, expected",
    [("done", 0.001, "completed"), ("done", DRAG_LIMIT_M + 1e-4, "dragged"), ("halted", 0.0, "halted"),
     ("halted", 0.02, "dragged"), ("lowering", 0.0, "halted")],
)
def test_classify(phase, drag, expected):
    assert classify(phase, drag) == expected


def test_record_json_has_the_stable_keys_and_no_nan():
    rec = RunRecord(scenario="paper-sim-1", controller="proposed", outcome="completed", halt_reason=None,
                    drag_mm=0.3, final_fork_tilt_deg=-4.0, final_true_relative_tilt_deg=0.1,
                    final_estimated_relative_tilt_deg=0.12, tilt_error_rms_deg=0.02, tracking_rate_hz=10.0,
                    unload_time_s=20.0, seed=1, surface_final_deg=float("nan"), events=[(1.0, "lowering")],
                    camera_backend="raycast", camera_fallback_reason="no OpenGL context (MUJOCO_GL=egl): ...")
    d = json.loads(json.dumps(rec.to_json(), allow_nan=False))
    for key in ["scenario", "controller", "outcome", "halt_reason", "drag_mm", "final_fork_tilt_deg",
                "final_true_relative_tilt_deg", "final_estimated_relative_tilt_deg", "tilt_error_rms_deg",
                "tracking_rate_hz", "unload_time_s", "seed", "camera_backend", "camera_fallback_reason"]:
        assert key in d
    assert d["surface_final_deg"] is None
    assert d["events"] == [{"t": 1.0, "event": "lowering"}]
    table = results_table([rec])
    assert "paper-sim-1" in table and "completed" in table
    assert "camera: ray casting instead of the depth renderer:" in table
    assert "no OpenGL context" in table
