"""Closed loop: a controller drives the simulated truck through a scenario.

This is an adapter (it imports the simulator); the controller it drives is the same object
that would drive a real truck.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterable, Sequence

import numpy as np

from ..config import Config, config_to_yaml
from ..control import ScheduledRunner, make_controller
from ..kinematics import make_kinematics
from ..tracking import make_config_tracker
from .estimates import EstimateLog, EstimateRecorder
from .plots import plot_run, plot_summary
from .records import RunRecord, classify, load_check_wait, phase_times

if TYPE_CHECKING:
    from ..sim import EpisodeLog, Recorder

__all__ = ["RunResult", "run_scenario", "summarize", "reproduce", "PAPER_SCENARIOS", "write_results"]

PAPER_SCENARIOS = [f"paper-sim-{i}" for i in range(1, 5)] + [f"paper-truck-{i}" for i in range(1, 5)]
DEG = 180.0 / math.pi


@dataclass
class RunResult:
    """One run: its record, the episode's log, the controller's estimates, the effective config."""

    record: RunRecord
    log: EpisodeLog
    estimates: EstimateLog
    config: Config


def run_scenario(
    base_cfg: Config,
    name: str,
    controller: str | None = None,
    seed: int | None = None,
    extra_overrides: Sequence[str] = (),
    settle_s: float = 1.0,
    on_progress: Callable[[float, float], None] | None = None,
    extra_recorder: Callable[[object], Recorder] | None = None,
) -> RunResult:
    """Run one scenario to the controller's end (DONE/HALTED, then ``settle_s`` holding still
    so that what the pallet does after the tines are out is measured) or the scenario's
    time limit.

    ``controller``: ``"proposed"``, ``"none"`` or ``None`` for the scenario's own choice;
    ``extra_overrides`` go on top of the scenario's own. ``on_progress(t, t_max)`` is called
    now and then (for a progress bar). ``extra_recorder(controller)`` makes one more
    :class:`~palletrack.sim.Recorder` for the run (e.g. a bag writer).
    """
    from ..sim import UnloadEnv, get_scenario, run_episode

    scenario = get_scenario(name)
    kind = controller or scenario.controller
    env = UnloadEnv(base_cfg, scenario, overrides=extra_overrides, seed=seed)
    cfg = env.cfg
    kin = make_kinematics(cfg)
    # sensors: listed -> every sensor's frames feed one multi-sensor tracker; else the mast camera
    tracker = make_config_tracker(cfg)
    # tracking runs off the control loop; its result is ready sim.tracker_latency_s after the
    # frame (or the measured compute time when that is null) while the physics goes on
    runner = ScheduledRunner(tracker, cfg.sim.tracker_latency_s)
    ctl = make_controller(cfg, kind, tracker=tracker, kinematics=kin, runner=runner)
    est_recorder = EstimateRecorder(ctl, on_progress, scenario.max_duration_s)
    recorder = est_recorder if extra_recorder is None else _Both(est_recorder, extra_recorder(ctl))
    wall0 = time.perf_counter()
    try:
        log = run_episode(env, ctl, scenario.max_duration_s, recorder=recorder, tail_s=settle_s)
    finally:
        env.close()
    wall = time.perf_counter() - wall0
    estimates = est_recorder.estimates()
    wd = ctl.mem.withdrawal
    bound = round(wd.distance_bound, 4) if wd is not None else None
    record = summarize(log, estimates, kind, name, wall, ctl.events, bound, ctl.params.mode)
    return RunResult(record, log, estimates, cfg)


class _Both:
    """Two recorders, called in order."""

    def __init__(self, first, second):
        self.parts = (first, second)

    def on_reset(self, env, obs) -> None:
        for r in self.parts:
            r.on_reset(env, obs)

    def on_step(self, obs, command) -> None:
        for r in self.parts:
            r.on_step(obs, command)

    def on_end(self, log) -> None:
        for r in self.parts:
            r.on_end(log)


def summarize(
    log: EpisodeLog,
    est: EstimateLog,
    kind: str,
    name: str,
    wall: float,
    events: Sequence[tuple[float, str]] = (),
    withdraw_bound: float | None = None,
    mode: str = "paper",
) -> RunRecord:
    """The run's record from its log (truth, commands) and the controller's estimates."""
    f = log.final_truth
    drag = log.drag_m if log.drag_m is not None else 0.0
    outcome, why = classify(log.end_reason, log.final_phase, log.drag_m, f.tip_clearance, log.halt_reason)
    ok = est.ok
    err = (est.relative_tilt - log.truth["relative_tilt"])[ok]
    updated = np.isfinite(est.valid)
    n_updates = int(np.sum(updated))
    t_track = est.t[updated]
    span = float(t_track[-1] - t_track[0]) if t_track.size > 1 else 0.0
    est_final = est.relative_tilt[ok][-1] * DEG if np.any(ok) else None
    lat = est.elapsed_s[np.isfinite(est.elapsed_s)]
    shift = np.abs(est.load_shift[np.isfinite(est.load_shift)]) if est.load_shift.size else np.empty(0)
    stamped = ok & np.isfinite(est.frame_stamp) if est.frame_stamp.size == ok.size else np.zeros(0, dtype=bool)
    at_frame = (np.abs(est.relative_tilt[stamped] - np.interp(est.frame_stamp[stamped], log.t, log.truth["relative_tilt"]))
                if stamped.size else np.empty(0))
    t_done = log.done_time_s
    return RunRecord(
        scenario=name,
        controller=kind,
        outcome=outcome,
        halt_reason=log.halt_reason,
        drag_mm=round(drag * 1000.0, 2),
        final_fork_tilt_deg=round(float(f.tilt * DEG), 3),
        final_true_relative_tilt_deg=round(float(f.relative_tilt * DEG), 3),
        final_estimated_relative_tilt_deg=None if est_final is None else round(float(est_final), 3),
        tilt_error_rms_deg=round(float(np.sqrt(np.mean(err**2)) * DEG), 4) if err.size else None,
        tracking_rate_hz=round((n_updates - 1) / span, 2) if span > 0 else 0.0,
        unload_time_s=round(t_done - float(log.t[0]), 2) if t_done is not None else None,
        seed=log.seed,
        final_phase=log.final_phase,
        surface_final_deg=round(float(f.surface_pitch * DEG), 3),
        tracker_latency_median_ms=round(float(np.median(lat)) * 1000.0, 2) if lat.size else None,
        invalid_estimates=int(np.sum(est.valid == 0)),
        sim_time_s=round(float(log.t[-1] - log.t[0]), 2),
        wall_time_s=round(wall, 2),
        events=list(events),
        outcome_reason=why,
        final_tip_clearance_m=round(float(f.tip_clearance), 4),
        truck_travel_m=round(log.truck_travel_m, 4),
        camera_backend=log.camera_backend,
        camera_fallback_reason=log.camera_fallback_reason,
        withdraw_distance_bound_m=withdraw_bound,
        phase_s=phase_times(events, float(log.t[-1])),
        load_check_judged=int(shift.size),
        max_load_shift_deg=round(float(shift.max() * DEG), 3) if shift.size else None,
        pallet_surface_estimates=sum(1 for k in np.flatnonzero(ok) if k < len(est.surfaces) and est.surfaces[k] == "pallet"),
        max_tilt_error_deg=round(float(at_frame.max() * DEG), 3) if at_frame.size else None,
        load_check_wait_s=load_check_wait(events, float(log.t[-1])),
        controller_mode=mode,
    )


def write_results(results: Iterable[RunResult], out: Path) -> Path:
    """results.json, the effective config of each run and a PNG per run."""
    out.mkdir(parents=True, exist_ok=True)
    results = list(results)
    records = []
    for r in results:
        stem = f"{r.record.scenario}_{r.record.controller}"
        plot_run(r.log, r.estimates, r.record, out / f"{stem}.png", r.config.controller.tilt_threshold_deg)
        (out / f"{stem}.config.yaml").write_text(config_to_yaml(r.config))
        records.append(r.record.to_json())
    path = out / "results.json"
    path.write_text(json.dumps(records, indent=2) + "\n")
    return path


def reproduce(
    base_cfg: Config,
    out: Path,
    names: Sequence[str] = PAPER_SCENARIOS,
    extra_overrides: Sequence[str] = (),
    on_run: Callable[[str], Callable[[float, float], None] | None] | None = None,
    seed: int | None = None,
    extra_recorder_for: Callable[[str], Callable[[object], Recorder]] | None = None,
) -> list[RunResult]:
    """Run the paper's scenarios, write results.json, configs, per-run and summary plots.

    ``seed`` replaces every scenario's own seed (sensor noise, cabbage layout) when given;
    ``extra_recorder_for(name)`` gives the ``extra_recorder`` of that scenario's run.
    """
    results = []
    for name in names:
        progress = on_run(name) if on_run is not None else None
        results.append(
            run_scenario(base_cfg, name, seed=seed, extra_overrides=extra_overrides, on_progress=progress,
                         extra_recorder=extra_recorder_for(name) if extra_recorder_for is not None else None)
        )
    write_results(results, out)
    sims = [(r.log, r.estimates, r.record) for r in results if r.record.scenario.startswith("paper-sim")]
    trucks = [(r.log, r.estimates, r.record) for r in results if r.record.scenario.startswith("paper-truck")]
    if sims:
        plot_summary(sims, out / "summary_paper_sim.png", "Table I cases in simulation (paper Fig. 8/9)")
    if trucks:
        plot_summary(trucks, out / "summary_paper_truck.png", "Table II conditions in simulation")
    return results
