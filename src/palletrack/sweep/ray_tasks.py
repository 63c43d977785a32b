"""The Ray backend: the same runs as Ray tasks, on a local Ray instance or a cluster.

Each run is one task (``num_cpus=1``, no retries: a run that fails is a result, not
something to hide by re-running). At most as many tasks are in flight as there are CPUs
(or ``workers``), so a task's time limit counts from about when it starts; a task past its
limit is cancelled with ``force=True`` (its worker process is killed). If Ray is already
initialized (a test, a notebook) that instance is used and left running; otherwise one is
started (``address`` None: a local instance of ``workers`` CPUs; else that cluster's
address, e.g. ``auto`` or ``ray://host:10001``) and shut down at the end. On a cluster every
node needs palletrack installed with the ``sim`` extra: a first tiny task checks that the
workers can import the simulator, so a broken cluster stops the sweep at once.
"""

from __future__ import annotations

import time
from typing import Iterable, Iterator

from .errors import SweepError
from .execute import WORKER_ENV, RunFn, execute, failure
from .sampling import RunTask

__all__ = ["import_ray", "run_ray", "PROBE_TIMEOUT_S"]

PROBE_TIMEOUT_S = 300.0


def import_ray():
    try:
        import ray
    except ModuleNotFoundError as exc:
        if exc.name != "ray":  # installed but broken: a real error
            raise
        raise SweepError("the ray backend needs ray, not installed: pip install 'palletrack[ray]'") from None
    return ray


def _worker_check() -> str:
    """Runs in a Ray worker: can it import the simulator? (Its GL backend is chosen here too.)"""
    import palletrack.sim  # noqa: F401

    return palletrack.sim.__file__


def _probe(ray, runtime_env: dict) -> None:
    """One tiny task before the runs: a cluster whose workers cannot import palletrack (not
    installed on a node, a broken runtime env) stops here, not with 500 error rows."""
    ref = ray.remote(num_cpus=1, max_retries=0, runtime_env=runtime_env)(_worker_check).remote()
    done, _ = ray.wait([ref], timeout=PROBE_TIMEOUT_S)
    if not done:
        ray.cancel(ref, force=True)
        raise SweepError(f"no Ray worker ran a first task within {PROBE_TIMEOUT_S:g} s (no free CPU?)")
    try:
        ray.get(ref)
    except ray.exceptions.RayError as exc:
        lines = str(exc).strip().splitlines() or [type(exc).__name__]
        raise SweepError(f"Ray workers cannot run palletrack's simulator: {lines[-1]}") from None


def run_ray(
    tasks: Iterable[RunTask], run_fn: RunFn, workers: int | None, time_limit_s: float, address: str | None = None
) -> Iterator[dict]:
    ray = import_ray()
    started_here = False
    if not ray.is_initialized():
        kwargs = dict(include_dashboard=False, log_to_driver=False)
        if address is None:
            kwargs["num_cpus"] = workers
        ray.init(address=address, **kwargs)
        started_here = True
    # the environment per task, so that it holds on a Ray someone else initialized too
    remote_env = {"env_vars": dict(WORKER_ENV)}
    pending = list(tasks)[::-1]
    inflight: dict = {}  # ObjectRef -> (task, start time)
    try:
        _probe(ray, remote_env)
        remote = ray.remote(num_cpus=1, max_retries=0, runtime_env=remote_env)(execute)
        slots = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        while pending or inflight:
            while pending and len(inflight) < slots:
                task = pending.pop()
                inflight[remote.remote(run_fn, task)] = (task, time.monotonic())
            next_deadline = min(t0 + time_limit_s for _, t0 in inflight.values())
            timeout = max(0.0, min(next_deadline - time.monotonic(), 5.0))
            done, _ = ray.wait(list(inflight), num_returns=1, timeout=timeout)
            for ref in done:
                task, t0 = inflight.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayError as exc:  # the worker crashed or the task was lost
                    lines = str(exc).strip().splitlines() or [type(exc).__name__]
                    result = failure(task, f"{type(exc).__name__}: {lines[-1]}", time.monotonic() - t0)
                yield result
            now = time.monotonic()
            for ref, (task, t0) in list(inflight.items()):
                if now - t0 > time_limit_s:
                    ray.cancel(ref, force=True)
                    del inflight[ref]
                    yield failure(task, f"exceeded the per-run time limit of {time_limit_s:g} s (killed)", now - t0)
    finally:
        for ref in inflight:
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()
