"""``run_sweep``: draw the runs, run them on a backend, store each row as it finishes."""

from __future__ import annotations

import importlib.util
import math
import time
from collections import Counter
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Protocol

from .errors import SweepError
from .execute import RunFn, simulate
from .sampling import DrawnRun, draw_runs
from .provenance import code_version
from .spec import SweepSpec, load_spec
from .store import ResultsStore

__all__ = ["BACKENDS", "Progress", "SweepSummary", "run_sweep", "make_row", "comparable_row"]

BACKENDS = ("local", "ray")

#: What differs between two runs of the same draw: where, when and how fast it ran (the
#: tracker's measured compute time included). Everything else must be equal on any backend.
#: This many runs in a row failing with the same error message stop the sweep.
MAX_SAME_ERRORS = 10

MEASURED_FIELDS = ("wall_time_s", "cpu_time_s", "worker", "backend", "finished")
MEASURED_RECORD_FIELDS = ("wall_time_s", "tracker_latency_median_ms")


class Progress(Protocol):
    """What :func:`run_sweep` reports to (the CLI's progress bar); the default does nothing."""

    def start(self, total: int, done: int, counts: Mapping[str, int]) -> None: ...

    def update(self, row: Mapping[str, Any], counts: Mapping[str, int]) -> None: ...

    def close(self) -> None: ...


class _NoProgress:
    def start(self, total, done, counts) -> None:
        pass

    def update(self, row, counts) -> None:
        pass

    def close(self) -> None:
        pass


@dataclass
class SweepSummary:
    out: Path
    planned: int
    done_before: int  # rows found on --resume
    ran: int  # runs finished in this call
    counts: Counter  # outcomes of all stored runs
    wall_time_s: float


def _finite(v: Any) -> Any:
    """NaN/inf become None (JSON has no NaN; a row must always be writable)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def make_row(draw: DrawnRun, result: Mapping[str, Any], spec: SweepSpec, backend: str) -> dict[str, Any]:
    """One stored row: what was drawn, whether it is feasible, what happened."""
    t = draw.task
    record = result.get("record") or {}
    return _finite({
        "index": t.index,
        "spec_hash": spec.hash,
        "sweep_seed": spec.seed,
        "scenario": t.scenario,
        "controller": t.controller,
        "seed": t.seed,
        "overrides": list(t.overrides),
        "command": draw.command,
        "values": draw.values,
        "fault": draw.fault,
        "attempts": draw.attempts,
        "factors": draw.factors,
        "feasible": draw.feasibility.feasible,
        "required_tilt_deg": draw.feasibility.required_tilt_deg,
        "infeasible_reason": draw.feasibility.reason,
        "outcome": result["outcome"],
        # why it is not "completed": the outcome's own reason (classify), else the controller's
        # halt reason, else the error
        "reason": record.get("outcome_reason") or record.get("halt_reason") or result.get("error"),
        "halt_reason": record.get("halt_reason"),
        "error": result.get("error"),
        "traceback": result.get("traceback"),
        "record": result.get("record"),
        "wall_time_s": result.get("wall_time_s"),
        "cpu_time_s": result.get("cpu_time_s"),
        "worker": result.get("worker"),
        "backend": backend,
        "code": result.get("code") or code_version(),  # what the worker imported
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    })


def comparable_row(row: Mapping[str, Any]) -> dict[str, Any]:
    """``row`` without the measured fields: equal for the same spec, seed and index."""
    out = {k: v for k, v in row.items() if k not in MEASURED_FIELDS}
    if out.get("record") is not None:
        out["record"] = {k: v for k, v in out["record"].items() if k not in MEASURED_RECORD_FIELDS}
    return out


def _require_simulator() -> None:
    # find_spec, not import: mujoco picks its GL backend from MUJOCO_GL when first imported,
    # and palletrack.sim sets that before it imports mujoco
    if importlib.util.find_spec("mujoco") is None:
        raise SweepError("a sweep needs mujoco, not installed: pip install 'palletrack[sim]'")


def run_sweep(
    spec: SweepSpec | str | Path | None = None,
    out: str | Path = "out/sweep",
    n: int | None = None,
    workers: int | None = None,
    backend: str = "local",
    address: str | None = None,
    resume: bool = False,
    seed: int | None = None,
    progress: Progress | None = None,
    run_fn: RunFn | None = None,
    retry_errors: bool = False,
) -> SweepSummary:
    """Run a sweep into ``out`` (see :mod:`palletrack.sweep`).

    ``spec``: a parsed spec, a YAML path, or None for the built-in default. ``n``: runs
    0..n-1 (default: the spec's ``runs``; a larger n on ``--resume`` extends the sweep).
    ``seed`` replaces the spec's seed. ``run_fn`` replaces the simulation (tests).
    ``retry_errors`` (with ``resume``) runs the runs stored as ``error`` again.
    Every draw is validated before the first run starts. :data:`MAX_SAME_ERRORS` runs in a
    row failing with the same error stop the sweep (:class:`SweepError`): that is a broken
    installation or a bug, not a finding.
    """
    if backend not in BACKENDS:
        raise SweepError(f"unknown backend {backend!r}: expected {' or '.join(BACKENDS)}")
    if workers is not None and workers < 1:
        raise SweepError(f"--workers must be >= 1, not {workers}")
    if backend == "ray":
        from .ray_tasks import import_ray

        import_ray()  # a missing extra is one line, before anything is drawn
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    if seed is not None:
        spec = spec.with_seed(seed)
    runs = spec.runs if n is None else n
    if runs < 1:
        raise SweepError(f"--n must be >= 1, not {runs}")
    _require_simulator()
    from ..config import load_config

    store = ResultsStore(Path(out))
    progress = progress or _NoProgress()
    t0 = time.perf_counter()
    try:
        stored = store.open(spec, runs, resume, retry_errors)
        done = {r["index"] for r in stored}
        counts = Counter(r["outcome"] for r in stored)
        todo = [i for i in range(runs) if i not in done]
        draws = {d.task.index: d for d in draw_runs(spec, load_config(), todo)}
        progress.start(runs, len(done & set(range(runs))), counts)
        tasks = [d.task for d in draws.values()]
        fn = run_fn or simulate
        if backend == "local":
            from .local_pool import default_workers, run_local

            results = run_local(tasks, fn, workers or default_workers(), spec.run_time_limit_s)
        else:
            from .ray_tasks import run_ray

            results = run_ray(tasks, fn, workers, spec.run_time_limit_s, address)
        ran, same_errors, last_error = 0, 0, None
        try:
            for result in results:
                row = make_row(draws[result["index"]], result, spec, backend)
                store.append(row)
                ran += 1
                counts[row["outcome"]] += 1
                progress.update(row, counts)
                if row["error"] is None:
                    same_errors = 0
                elif row["error"] == last_error:
                    same_errors += 1
                else:
                    same_errors = 1
                last_error = row["error"]
                if same_errors >= MAX_SAME_ERRORS:
                    raise SweepError(
                        f"{same_errors} runs in a row failed with: {last_error}; fix that, then continue with "
                        "--resume --retry-errors"
                    )
        finally:
            results.close()
    finally:
        progress.close()
        store.close()
    return SweepSummary(Path(out), runs, len(done), ran, counts, time.perf_counter() - t0)
