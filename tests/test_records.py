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
    "end, phase, drag, tips, expected, why",
    [
        ("done", "done", 0.001, 0.12, "completed", None),
        ("done", "done", None, 0.12, "completed", None),
        # the controller's claim is not enough: the tines are still 0.26 m in
        ("done", "done", 0.0, -0.26, "unsafe", "tines still 260 mm inside the pallet"),
        ("done", "done", 0.0, 0.0, "unsafe", "tines still 0 mm inside"),
        ("done", "done", DRAG_LIMIT_M + 1e-4, 0.12, "dragged", "moved 5.1 mm on the surface"),
        # the paper's Case 4: the pallet dragged along with the tines still in it
        ("done", "done", 0.183, -0.047, "dragged", "moved 183.0 mm"),
        ("halted", "halted", 0.02, -0.5, "dragged", "moved 20.0 mm"),
        ("halted", "halted", None, -1.06, "halted", "wedged"),
        # the run's time limit is not a halt
        ("timeout", "lowering", None, -1.06, "timeout", "time limit was reached in phase lowering"),
        ("timeout", "withdrawing", 0.03, -0.4, "dragged", "moved 30.0 mm"),
    ],
)
def test_classify_decides_from_the_truth(end, phase, drag, tips, expected, why):
    outcome, reason = classify(end, phase, drag, tips, halt_reason="the pallet is wedged" if end == "halted" else None)
    assert outcome == expected
    assert (reason is None) if why is None else (why in reason)


def test_record_json_has_the_stable_keys_and_no_nan():
    rec = RunRecord(scenario="paper-sim-1", controller="proposed", outcome="completed", halt_reason=None,
                    drag_mm=0.3, final_fork_tilt_deg=-4.0, final_true_relative_tilt_deg=0.1,
                    final_estimated_relative_tilt_deg=0.12, tilt_error_rms_deg=0.02, tracking_rate_hz=10.0,
                    unload_time_s=20.0, seed=1, surface_final_deg=float("nan"), events=[(1.0, "lowering")],
                    camera_backend="raycast", camera_fallback_reason="no OpenGL context (MUJOCO_GL=egl): ...",
                    final_tip_clearance_m=0.13, truck_travel_m=1.19)
    d = json.loads(json.dumps(rec.to_json(), allow_nan=False))
    for key in ["scenario", "controller", "outcome", "halt_reason", "drag_mm", "final_fork_tilt_deg",
                "final_true_relative_tilt_deg", "final_estimated_relative_tilt_deg", "tilt_error_rms_deg",
                "tracking_rate_hz", "unload_time_s", "seed", "camera_backend", "camera_fallback_reason",
                "final_tip_clearance_m", "truck_travel_m", "outcome_reason"]:
        assert key in d
    assert d["surface_final_deg"] is None
    assert d["events"] == [{"t": 1.0, "event": "lowering"}]
    table = results_table([rec])
    assert "paper-sim-1" in table and "completed" in table
    assert "camera: ray casting instead of the depth renderer:" in table
    unsafe = RunRecord(**{**rec.__dict__, "scenario": "paper-truck-1", "outcome": "unsafe",
                          "outcome_reason": "the controller reported done with the tines still 262 mm inside"})
    assert "paper-truck-1 (proposed) unsafe: the controller reported done" in results_table([rec, unsafe])
    assert "no OpenGL context" in table


def test_phase_times_split_the_unload_and_count_a_return_to_lowering():
    from palletrack.experiments.records import phase_times

    events = [(0.0, "lowering"), (0.1, "tracking started"), (5.16, "aligning"), (5.2, "lowering"), (6.0, "aligning"),
              (6.5, "withdrawing"), (17.5, "done"), (18.0, "not a phase")]
    t = phase_times(events, 19.0)
    assert t == {"lowering": pytest.approx(5.16 + 0.8), "aligning": pytest.approx(0.04 + 0.5), "withdrawing": pytest.approx(11.0)}
    halted = phase_times([(0.0, "lowering"), (3.0, "halted: wedged")], 9.0)
    assert halted == {"lowering": 3.0, "aligning": 0.0, "withdrawing": 0.0}
