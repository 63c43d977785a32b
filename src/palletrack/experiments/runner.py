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
from typing import Callable, Iterable, Sequence

import numpy as np

from ..config import Config, config_to_yaml
from ..control import Phase
from ..control.controller import make_controller
from ..kinematics import make_kinematics
from ..tracking import make_tracker
from .plots import plot_run, plot_summary
from .records import RunRecord, Trace, classify, drag_during

__all__ = ["RunResult", "TraceRecorder", "run_scenario", "reproduce", "PAPER_SCENARIOS", "write_results"]

PAPER_SCENARIOS = [f"paper-sim-{i}" for i in range(1, 5)] + [f"paper-truck-{i}" for i in range(1, 5)]
DEG = 180.0 / math.pi


@dataclass
class RunResult:
    record: RunRecord
    trace: Trace
    config: Config


class TraceRecorder:
    """Collects a :class:`Trace` from :func:`palletrack.sim.run_episode`: the simulator's
    truth plus what the controller measured, estimated and commanded at every step."""

    def __init__(self, controller, on_progress: Callable[[float, float], None] | None = None, t_max: float = 0.0):
        self.ctl = controller
        self.on_progress = on_progress
        self.t_max = t_max
        self.rows: dict[str, list] = {k: [] for k in Trace.__dataclass_fields__}
        self.last_state = None

    def on_reset(self, env, obs) -> None:
        self.last_state = obs.state

    def on_step(self, obs, cmd) -> None:
        if obs.state is not None:
            self.last_state = obs.state
        info = self.ctl.last_info
        # during the episode's tail the controller is not stepped: no new estimate then
        e = info.estimate if info is not None and info.t == obs.t else None
        tr, s, r = obs.truth, self.last_state, self.rows
        r["t"].append(obs.t)
        r["phase"].append(cmd.phase.value)
        r["fork_height"].append(s.fork_height if s else math.nan)
        r["tilt"].append(s.tilt if s else math.nan)
        r["tilt_reference"].append(cmd.tilt_reference)
        r["limit_switch"].append(bool(s.limit_switch) if s else False)
        r["lift_command"].append(cmd.lift_velocity)
        r["drive_command"].append(cmd.drive_velocity)
        r["est_relative_tilt"].append(e.relative_tilt if e is not None and e.valid else math.nan)
        r["est_height_offset"].append(e.height_offset if e is not None and e.valid else math.nan)
        r["est_valid"].append(math.nan if e is None else float(e.valid))
        r["est_elapsed"].append(e.elapsed_s if e is not None else math.nan)
        r["true_relative_tilt"].append(tr.relative_tilt)
        r["true_fork_tilt"].append(tr.tilt)
        r["pallet_surface_xy"].append(np.asarray(tr.pallet_displacement_xy, dtype=float))
        r["pallet_displacement"].append(tr.pallet_displacement)
        r["surface_pitch"].append(tr.surface_pitch)
        if self.on_progress is not None and len(r["t"]) % 25 == 0:
            self.on_progress(obs.t, self.t_max)

    def on_end(self, log) -> None:
        if self.on_progress is not None:
            t_end = self.rows["t"][-1] if self.rows["t"] else 0.0
            self.on_progress(t_end, t_end)  # the run ended here

    def trace(self) -> Trace:
        return Trace(
            **{
                k: (v if k == "phase" else np.asarray(v, dtype=bool if k == "limit_switch" else float))
                for k, v in self.rows.items()
            }
        )


def run_scenario(
    base_cfg: Config,
    name: str,
    controller: str | None = None,
    seed: int | None = None,
    extra_overrides: Sequence[str] = (),
    settle_s: float = 1.0,
    on_progress: Callable[[float, float], None] | None = None,
) -> RunResult:
    """Run one scenario to the controller's end (DONE/HALTED, then ``settle_s`` holding still
    so that what the pallet does after the tines are out is measured) or the scenario's
    time limit.

    ``controller``: ``"proposed"``, ``"none"`` or ``None`` for the scenario's own choice;
    ``extra_overrides`` go on top of the scenario's own. ``on_progress(t, t_max)`` is called
    now and then (for a progress bar).
    """
    from ..sim import UnloadEnv, get_scenario, run_episode

    scenario = get_scenario(name)
    kind = controller or scenario.controller
    env = UnloadEnv(base_cfg, scenario, overrides=extra_overrides, seed=seed)
    cfg = env.cfg
    kin = make_kinematics(cfg)
    ctl = make_controller(cfg, kind, tracker=make_tracker(cfg), kinematics=kin)
    recorder = TraceRecorder(ctl, on_progress, scenario.max_duration_s)
    wall0 = time.perf_counter()
    try:
        run_episode(env, ctl, scenario.max_duration_s, recorder=recorder, tail_s=settle_s)
    finally:
        env.close()
    wall = time.perf_counter() - wall0
    record = summarize(recorder.trace(), ctl, kind, name, env.seed, wall)
    return RunResult(record, recorder.trace(), cfg)


def summarize(trace: Trace, ctl, kind: str, name: str, seed: int, wall: float) -> RunRecord:
    t_withdraw = trace.phase_start("withdrawing")
    drag = drag_during(trace, t_withdraw)
    final_phase = ctl.phase.value
    if ctl.phase not in (Phase.DONE, Phase.HALTED):
        halt_reason = f"scenario time limit reached in phase {final_phase}"
    else:
        halt_reason = ctl.halt_reason
    outcome = classify(final_phase, drag)
    ok = trace.est_valid == 1
    err = (trace.est_relative_tilt - trace.true_relative_tilt)[ok]
    n_updates = int(np.sum(np.isfinite(trace.est_valid)))
    t_track = trace.t[np.isfinite(trace.est_valid)]
    span = float(t_track[-1] - t_track[0]) if t_track.size > 1 else 0.0
    est_final = trace.est_relative_tilt[ok][-1] * DEG if np.any(ok) else None
    lat = trace.est_elapsed[np.isfinite(trace.est_elapsed)]
    t_done = trace.phase_start("done")
    return RunRecord(
        scenario=name,
        controller=kind,
        outcome=outcome,
        halt_reason=halt_reason,
        drag_mm=round(drag * 1000.0, 2),
        final_fork_tilt_deg=round(float(trace.tilt[-1] * DEG), 3),
        final_true_relative_tilt_deg=round(float(trace.true_relative_tilt[-1] * DEG), 3),
        final_estimated_relative_tilt_deg=None if est_final is None else round(float(est_final), 3),
        tilt_error_rms_deg=round(float(np.sqrt(np.mean(err**2)) * DEG), 4) if err.size else None,
        tracking_rate_hz=round((n_updates - 1) / span, 2) if span > 0 else 0.0,
        unload_time_s=round(t_done - float(trace.t[0]), 2) if t_done is not None else None,
        seed=seed,
        final_phase=final_phase,
        surface_final_deg=round(float(trace.surface_pitch[-1] * DEG), 3),
        tracker_latency_median_ms=round(float(np.median(lat)) * 1000.0, 2) if lat.size else None,
        invalid_estimates=int(np.sum(trace.est_valid == 0)),
        sim_time_s=round(float(trace.t[-1] - trace.t[0]), 2),
        wall_time_s=round(wall, 2),
        events=list(ctl.events),
    )


def write_results(results: Iterable[RunResult], out: Path) -> Path:
    """results.json, the effective config of each run and a PNG per run."""
    out.mkdir(parents=True, exist_ok=True)
    results = list(results)
    records = []
    for r in results:
        stem = f"{r.record.scenario}_{r.record.controller}"
        plot_run(r.trace, r.record, out / f"{stem}.png", r.config.controller.tilt_threshold_deg)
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
) -> list[RunResult]:
    """Run the paper's scenarios, write results.json, configs, per-run and summary plots.

    ``seed`` replaces every scenario's own seed (sensor noise, cabbage layout) when given.
    """
    results = []
    for name in names:
        progress = on_run(name) if on_run is not None else None
        results.append(
            run_scenario(base_cfg, name, seed=seed, extra_overrides=extra_overrides, on_progress=progress)
        )
    write_results(results, out)
    sims = [(r.trace, r.record) for r in results if r.record.scenario.startswith("paper-sim")]
    trucks = [(r.trace, r.record) for r in results if r.record.scenario.startswith("paper-truck")]
    if sims:
        plot_summary(sims, out / "summary_paper_sim.png", "Table I cases in simulation (paper Fig. 8/9)")
    if trucks:
        plot_summary(trucks, out / "summary_paper_truck.png", "Table II conditions in simulation")
    return results
