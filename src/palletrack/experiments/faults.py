"""Every simulator fault (``sim.faults.*``) on an "up" and a "down" scenario, closed loop.

What must hold for each run (issue 8): the physics says ``completed`` (no drag) or
``halted`` with a reason naming the fault's symptom -- never ``dragged``, ``unsafe`` or
``timeout``; the truck's true travel during withdrawal stays within the controller's
distance bound + 5 cm; after the controller halts, every command from 100 ms on commands no
motion. :func:`run_faults` runs the table (in a process pool), :func:`fault_table` prints it.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

__all__ = ["FAULTS", "SCENARIOS", "FaultCase", "FaultRun", "run_fault", "run_faults", "fault_table"]

SCENARIOS = ("paper-truck-1", "paper-truck-2")  # empty pallet: 4 deg up, 2 deg down


@dataclass(frozen=True)
class FaultCase:
    """A fault as ``--set`` overrides and the words a halt reason may use for its symptom."""

    name: str
    overrides: tuple[str, ...]
    symptoms: tuple[str, ...]


FAULTS = (
    FaultCase("odometry frozen", ("sim.faults.odometry_freeze_at_s=0.0",), ("frozen",)),
    FaultCase("odometry x1.5", ("sim.faults.odometry_scale=1.5",), ("over-reports", "faster than the drive")),
    FaultCase("odometry x0.5", ("sim.faults.odometry_scale=0.5",), ("slipping", "frozen")),
    FaultCase("switch stuck on", ("sim.faults.limit_switch_stuck=on",), ("limit switch",)),
    FaultCase("switch stuck off", ("sim.faults.limit_switch_stuck=off",), ("limit switch", "released")),
    FaultCase("camera dropout 2 s", ("sim.faults.camera_dropout_s=[1.0,3.0]",), ("no usable camera frame",)),
    FaultCase("camera frozen 2 s", ("sim.faults.camera_freeze_s=[1.0,3.0]",), ("camera frozen",)),
    FaultCase("camera latency 150 ms", ("sim.faults.camera_latency_s=0.15",), ("old",)),
    FaultCase("state dropout 1 s", ("sim.faults.state_dropout_s=[2.0,3.0]",), ("stale",)),
    FaultCase("truck clock +1000 s", ("sim.faults.state_clock_offset_s=1000.0",), ()),
    FaultCase("tilt sensor bias 0.5 deg", ("sim.faults.tilt_sensor_bias_deg=0.5",), ("align", "disagree")),
    FaultCase("camera pitch error 1 deg", ("sim.faults.camera_pitch_error_deg=1.0",), ("disagree", "align")),
    FaultCase("camera xyz error 2 cm", ("sim.faults.camera_xyz_error_m=[0.02,0.0,0.02]",), ("disagree", "align")),
    FaultCase("mast slope error 5 %", ("sim.faults.mast_slope_error=0.05",), ("disagree", "align")),
    FaultCase("pallet 8 cm further out", ("sim.faults.pallet_offset_m=[0.08,0.0]",), ("disagree", "align")),
    FaultCase("pallet yawed 1 deg", ("sim.faults.pallet_yaw_deg=1.0",), ("disagree", "align", "roll")),
    FaultCase("tracker latency 150 ms", ("sim.tracker_latency_s=0.15",), ()),
    FaultCase("tracker latency 400 ms", ("sim.tracker_latency_s=0.4",), ("old",)),
)


@dataclass(frozen=True)
class FaultRun:
    fault: str
    scenario: str
    outcome: str
    halt_reason: str | None
    drag_mm: float
    truck_travel_m: float | None
    distance_bound_m: float | None
    halt_time_s: float | None
    stop_delay_s: float | None  # from the halt to the last motion command (0: the same step)
    symptom_ok: bool


def run_fault(case: FaultCase, scenario: str, seed: int | None = None) -> FaultRun:
    from ..config import load_config
    from .runner import run_scenario

    r = run_scenario(load_config(), scenario, seed=seed, extra_overrides=list(case.overrides) + ["tracker.num_threads=1"])
    rec, log = r.record, r.log
    t_halt = next((t for t, e in rec.events if e.startswith("halted")), None)
    delay = None
    if t_halt is not None:
        moving = (log.cmd_lift_velocity != 0.0) | (log.cmd_drive_velocity != 0.0)
        after = np.nonzero(moving & (log.t >= t_halt - 1e-9))[0]
        delay = float(log.t[after[-1]] - t_halt) if after.size else 0.0
    reason = rec.halt_reason or ""
    ok = rec.outcome == "completed" or any(s in reason for s in case.symptoms)
    return FaultRun(
        fault=case.name,
        scenario=scenario,
        outcome=rec.outcome,
        halt_reason=rec.halt_reason,
        drag_mm=rec.drag_mm,
        truck_travel_m=rec.truck_travel_m,
        distance_bound_m=rec.withdraw_distance_bound_m,
        halt_time_s=t_halt,
        stop_delay_s=delay,
        symptom_ok=ok,
    )


def _job(args):
    return run_fault(*args)


def run_faults(cases=FAULTS, scenarios=SCENARIOS, workers: int | None = None) -> list[FaultRun]:
    jobs = [(c, s) for c in cases for s in scenarios]
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    if workers <= 1:
        return [_job(j) for j in jobs]
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as ex:
        return list(ex.map(_job, jobs))


def fault_table(runs: list[FaultRun]) -> str:
    """Markdown: fault, scenario, outcome, reason, time from halt to the last motion command."""
    lines = ["| fault | scenario | outcome | drag mm | reason | stop after halt |", "|---|---|---|---|---|---|"]
    for r in runs:
        stop = "—" if r.stop_delay_s is None else f"{1000 * r.stop_delay_s:.0f} ms"
        reason = (r.halt_reason or "").replace("|", "/")
        lines.append(f"| {r.fault} | {r.scenario} | {r.outcome} | {r.drag_mm:.1f} | {reason} | {stop} |")
    return "\n".join(lines)

