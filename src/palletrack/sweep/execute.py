"""One run of a sweep inside a worker (a pool process or a Ray task).

:func:`execute` runs a :class:`~palletrack.sweep.sampling.RunTask` through a run
function — :func:`simulate` unless a test passes another — and returns a result mapping.
A run that raises is a result with outcome ``error`` and the last line of its traceback:
one broken corner of the parameter space must not stop a sweep of hundreds of runs. A run
that hangs or kills its process is turned into the same kind of result by the backend
(:func:`failure`).
"""

from __future__ import annotations

import os
import socket
import time
import traceback
from typing import Any, Callable

from .sampling import RENDER_ENV, RunTask

__all__ = ["RunFn", "simulate", "execute", "failure", "WORKER_ENV"]

#: Environment of every worker: OpenMP threads that spin while waiting steal the core the
#: simulator and the other workers need (README, "Tracker"); one thread per tracker; the
#: headless EGL context for the depth renderer (read by mujoco when it is first imported).
WORKER_ENV = {"OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": "1", **RENDER_ENV}

RunFn = Callable[[RunTask], dict]

_BASE_CFG = None


def _base_config():
    """The built-in defaults (what `palletrack simulate` starts from), loaded once per worker."""
    global _BASE_CFG
    if _BASE_CFG is None:
        from ..config import load_config

        _BASE_CFG = load_config()
    return _BASE_CFG


def simulate(task: RunTask) -> dict:
    """The real run: ``palletrack simulate`` with the task's scenario, controller, seed and
    overrides; returns ``RunRecord.to_json()``."""
    from ..experiments.runner import run_scenario

    result = run_scenario(
        _base_config(), task.scenario, controller=task.controller, seed=task.seed, extra_overrides=task.overrides
    )
    return result.record.to_json()


def _worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def failure(task: RunTask, message: str, wall_time_s: float, tb: str | None = None) -> dict[str, Any]:
    """The result of a run that did not finish: outcome ``error`` with a one-line message."""
    return {
        "index": task.index,
        "outcome": "error",
        "error": message,
        "traceback": tb,
        "record": None,
        "wall_time_s": round(wall_time_s, 3),
        "cpu_time_s": None,
        "worker": None,
    }


def execute(run_fn: RunFn, task: RunTask) -> dict[str, Any]:
    """Run one task; never raises for a failure of the run itself."""
    for k, v in WORKER_ENV.items():
        os.environ.setdefault(k, v)
    from .provenance import code_version

    code = code_version()  # of the checkout this worker imported (cached at its first run)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        record = run_fn(task)
    except Exception as exc:  # noqa: BLE001 - any failure of one run becomes that run's "error" row
        tb = "".join(traceback.format_exception(exc))
        last = traceback.format_exception_only(exc)[-1].strip()
        out = failure(task, last, time.perf_counter() - t0, tb[-4000:])
    else:
        out = {
            "index": task.index,
            "outcome": record["outcome"],
            "error": None,
            "traceback": None,
            "record": record,
            "wall_time_s": round(time.perf_counter() - t0, 3),
        }
    # CPU seconds of the worker process (all its threads): on a shared machine a better
    # measure of what a run costs than its wall time
    out["cpu_time_s"] = round(time.process_time() - c0, 3)
    out["worker"] = _worker_id()
    out["code"] = code
    return out
