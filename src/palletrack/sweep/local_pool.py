"""The local backend: a pool of worker processes (spawn) with a time limit per run.

``concurrent.futures`` cannot stop a worker that hangs, so the pool is a small one of its
own: each worker is a spawned process with a pipe; the parent hands out one task at a time,
waits on the pipes and the processes' sentinels, kills a worker whose run exceeds the time
limit (counted from when the worker says it started the run, so a fresh worker's imports do
not count) and replaces a worker that died (a segfault in native code). Both become
``error`` results; the other workers go on. A worker that cannot even start a run stops the
sweep (:class:`~palletrack.sweep.errors.SweepError`): every run would fail the same way.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections import deque
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Iterable, Iterator

from .errors import SweepError
from .execute import WORKER_ENV, RunFn, execute, failure
from .sampling import RunTask

__all__ = ["default_workers", "run_local", "START_TIMEOUT_S"]

#: A worker that has not begun its run this long after it was handed over is broken.
START_TIMEOUT_S = 300.0


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _worker_main(conn: Connection, run_fn: RunFn, env: dict[str, str]) -> None:
    os.environ.update(env)
    while True:
        try:
            task = conn.recv()
        except EOFError:  # the parent went away
            return
        if task is None:
            return
        conn.send(("started", task.index))
        conn.send(("result", execute(run_fn, task)))


@dataclass
class _Worker:
    process: mp.Process
    conn: Connection
    task: RunTask | None = None
    submitted: float = 0.0
    started: float | None = None  # when the worker said it began the run (its clock starts there)


class _Pool:
    def __init__(self, workers: int, run_fn: RunFn):
        self.ctx = mp.get_context("spawn")
        self.size = workers
        self.run_fn = run_fn
        self.env = {k: os.environ.get(k, v) for k, v in WORKER_ENV.items()}
        self.idle: list[_Worker] = []
        self.busy: list[_Worker] = []

    def _spawn(self) -> _Worker:
        parent, child = self.ctx.Pipe()
        # the environment is inherited at spawn: OpenMP reads it when small_gicp loads
        saved = {k: os.environ.get(k) for k in self.env}
        os.environ.update(self.env)
        try:
            p = self.ctx.Process(target=_worker_main, args=(child, self.run_fn, self.env), daemon=True)
            p.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        child.close()
        return _Worker(p, parent)

    def submit(self, task: RunTask) -> None:
        w = self._idle_worker() or self._spawn()
        w.task, w.submitted, w.started = task, time.monotonic(), None
        self.busy.append(w)
        try:
            w.conn.send(task)
        except OSError:  # it died since its last run: collect() reports it
            w.conn.close()

    def _idle_worker(self) -> _Worker | None:
        while self.idle:
            w = self.idle.pop()
            if w.process.is_alive():
                return w
            w.conn.close()
        return None

    def _retire(self, w: _Worker, kill: bool) -> None:
        self.busy.remove(w)
        if kill and w.process.is_alive():
            w.process.kill()
        w.process.join(timeout=10.0)
        w.conn.close()

    def _deadline(self, w: _Worker, time_limit_s: float) -> float:
        return w.submitted + START_TIMEOUT_S if w.started is None else w.started + time_limit_s

    def collect(self, time_limit_s: float) -> list[dict]:
        """Wait for at least one result (or a deadline), return what finished.

        A worker that dies or hangs before it starts its run (it could not import the run
        function, a broken environment) would fail every run the same way: that stops the
        sweep with :class:`SweepError` instead of filling it with error rows.
        """
        now = time.monotonic()
        next_deadline = min(self._deadline(w, time_limit_s) for w in self.busy)
        wait([w.conn for w in self.busy] + [w.process.sentinel for w in self.busy],
             timeout=max(0.0, min(next_deadline - now, 5.0)))
        out = []
        for w in list(self.busy):
            result = self._read(w)
            now = time.monotonic()
            if result is not None:
                out.append(result)
                self.busy.remove(w)
                self.idle.append(w)
            elif not w.process.is_alive() or w.conn.closed:
                message = self._died(w)
                self._retire(w, kill=True)
                if w.started is None:
                    raise SweepError(f"a worker process could not start a run: {message}")
                out.append(failure(w.task, message, now - w.started))
            elif now > self._deadline(w, time_limit_s):
                self._retire(w, kill=True)
                if w.started is None:
                    raise SweepError(f"a worker process did not start its run within {START_TIMEOUT_S:g} s")
                out.append(failure(w.task, f"exceeded the per-run time limit of {time_limit_s:g} s (killed)",
                                   now - w.started))
        return out

    @staticmethod
    def _read(w: _Worker) -> dict | None:
        """Take the worker's messages; its result if it has sent it."""
        try:
            while w.conn.poll():
                kind, payload = w.conn.recv()
                if kind == "started":
                    w.started = time.monotonic()
                else:
                    return payload
        except (EOFError, OSError):  # died (while sending)
            w.conn.close()
        return None

    @staticmethod
    def _died(w: _Worker) -> str:
        w.process.join(timeout=5.0)
        return f"worker process died (exit code {w.process.exitcode})"

    def close(self) -> None:
        for w in self.idle:
            try:
                w.conn.send(None)
            except OSError:
                pass
        for w in self.idle + self.busy:
            w.process.join(timeout=2.0)
            if w.process.is_alive():
                w.process.kill()
                w.process.join(timeout=5.0)
            w.conn.close()
        self.idle, self.busy = [], []


def run_local(tasks: Iterable[RunTask], run_fn: RunFn, workers: int, time_limit_s: float) -> Iterator[dict]:
    """Run ``tasks`` on ``workers`` spawned processes; yield each result as it finishes.

    Closing the generator early (Ctrl-C, an error while storing a row) stops the workers.
    """
    pending = deque(tasks)
    pool = _Pool(max(1, workers), run_fn)
    try:
        while pending or pool.busy:
            while pending and len(pool.busy) < pool.size:
                pool.submit(pending.popleft())
            yield from pool.collect(time_limit_s)
    finally:
        pool.close()
