"""Tracking in a worker process: ``palletrack run --tracking process`` (the default).

In a worker *thread* (:class:`~palletrack.control.ThreadedRunner`) the tracker shares the
GIL with the 50 Hz loop: numpy and ``small_gicp`` hold it for tens of milliseconds at a time,
and at load 6 the loop's command period reached 108 ms (``bench/link.py --track-hz 30``,
docs/deploy.md). :class:`ProcessRunner` has the same contract (one job at a time, a single
waiting slot that a newer frame replaces, results picked up by ``poll``) with the tracker in
a process started with ``spawn``: each frame is copied into a shared-memory slot (one per
sensor: with several sensors the other sensors' frames of the job too), the job's small parts
(kind, fork states, prior) go over a pipe, and the estimate comes back on it. A
thread of the loop's process waits on the pipe (releasing the GIL) and does the job's
``extra`` work (fast mode's surface measurement) when the result is in.

The tracker's state (reference, warm start, RNG) lives in the worker. ``tracker`` here is a
local, unstarted tracker of the same config (for what the controller asks of its geometry);
when a recorder has wrapped it in a :class:`~palletrack.record.bag.TrackerCallLog`, each
call is appended to that log as it comes back (without the frame: no ``pallet_points``).
"""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
import time
import traceback
from multiprocessing import resource_tracker, shared_memory
from typing import Callable

import numpy as np

from ..control.tracking_runner import TrackingJob, TrackingResult, run_job, supersede
from ..tracking.frame import Frame
from ..tracking.sensor_input import SensorFrame

__all__ = ["ProcessRunner", "start_deaf_to_ctrl_c"]


def start_deaf_to_ctrl_c(proc: mp.Process) -> None:
    """Start ``proc`` (spawn) with SIGINT ignored from its first instruction: Ctrl-C in a
    terminal reaches the whole process group, and ``run`` must stop its workers itself, in
    order, not find them dead (an ignored signal stays ignored across exec, and Python then
    installs no KeyboardInterrupt handler). The resource tracker, which shared memory
    starts on first use, is started here too, for the same reason."""
    if threading.current_thread() is not threading.main_thread():
        proc.start()
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        resource_tracker.ensure_running()
        proc.start()
    finally:
        signal.signal(signal.SIGINT, old)


def _worker(conn, cfg) -> None:
    """The tracking process: jobs in (the frames in shared memory), results out."""
    from ..tracking import make_config_tracker

    tracker = make_config_tracker(cfg)
    started = False
    slots: dict[str, shared_memory.SharedMemory] = {}

    def points(name, shape, dtype):
        if name not in slots:  # spawn shares the parent's resource tracker: the parent unlinks it
            slots[name] = shared_memory.SharedMemory(name=name)
        return np.ndarray(shape, dtype=dtype, buffer=slots[name].buf)

    conn.send(("ready",))
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                return
            (name, shape, dtype, stamp, sensor, seq), others, kind, state, prior = msg
            others = tuple(SensorFrame(o_sensor, points(o_name, o_shape, o_dtype), o_state, o_stamp)
                           for o_name, o_shape, o_dtype, o_stamp, o_sensor, o_state in others)
            job = TrackingJob(Frame(points(name, shape, dtype), stamp, sensor, seq), state, kind, prior, others=others)
            try:
                est, err, started, compute, _, start_result = run_job(tracker, job, started)
            except BaseException:
                conn.send(("error", traceback.format_exc()))
                return
            conn.send(("done", est, err, compute, start_result))
    finally:
        for shm in slots.values():
            shm.close()


class ProcessRunner:
    """A :class:`~palletrack.control.tracking_runner.TrackingRunner` with the tracker of
    ``cfg`` in a spawn-started process; ``clock`` is the controller's monotonic clock."""

    def __init__(self, cfg, clock: Callable[[], float] = time.monotonic, start_timeout_s: float = 60.0):
        from ..tracking import make_config_tracker

        self.tracker = make_config_tracker(cfg)
        self.clock = clock
        self.dropped = 0
        self._cv = threading.Condition()
        self._busy: TrackingJob | None = None
        self._queued: TrackingJob | None = None
        self._done: list[TrackingResult] = []
        self._error: str | None = None
        self._closed = False
        self._shm: dict[str, shared_memory.SharedMemory] = {}  # a slot per sensor
        self._conn, child = mp.Pipe()
        self._proc = mp.get_context("spawn").Process(target=_worker, args=(child, cfg), name="palletrack-tracking",
                                                     daemon=True)
        start_deaf_to_ctrl_c(self._proc)
        child.close()
        if not self._conn.poll(start_timeout_s) or self._conn.recv() != ("ready",):
            self._proc.kill()
            raise RuntimeError(f"the tracking process did not start within {start_timeout_s:.0f} s")
        self._thread = threading.Thread(target=self._receive, name="palletrack-tracking-results", daemon=True)
        self._thread.start()

    # --- the loop's side ---------------------------------------------------------------
    def submit(self, job: TrackingJob, now: float) -> None:
        with self._cv:
            if self._busy is None and self._error is None and not self._closed:
                self._send(job)
                return
            if self._queued is not None:
                self.dropped += 1
            self._queued = supersede(self._queued, job)

    def poll(self, now: float) -> list[TrackingResult]:
        with self._cv:
            if self._error is not None:
                raise RuntimeError(f"the tracking process failed:\n{self._error}")
            done, self._done = self._done, []
        return done

    def close(self) -> None:
        with self._cv:
            self._closed = True
        try:
            self._conn.send(None)
        except (OSError, ValueError):
            pass
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()
        self._thread.join(timeout=5.0)
        self._conn.close()
        for shm in self._shm.values():
            shm.close()
            shm.unlink()
        self._shm.clear()

    # --- with self._cv held ------------------------------------------------------------
    def _slot(self, sensor: str, points: np.ndarray) -> tuple[str, tuple, str]:
        """``points`` copied into the sensor's shared-memory slot: (slot name, shape, dtype)."""
        pts = np.ascontiguousarray(points)
        shm = self._shm.get(sensor)
        if shm is None or shm.size < pts.nbytes:
            if shm is not None:
                shm.close()
                shm.unlink()
            shm = self._shm[sensor] = shared_memory.SharedMemory(create=True, size=max(pts.nbytes, 1))
        np.ndarray(pts.shape, dtype=pts.dtype, buffer=shm.buf)[...] = pts
        return shm.name, pts.shape, pts.dtype.str

    def _send(self, job: TrackingJob) -> None:
        f = job.frame
        main = (*self._slot(f.sensor, f.points_C), f.stamp, f.sensor, f.seq)
        others = [(*self._slot(o.sensor, o.points), o.stamp, o.sensor, o.state) for o in job.others]
        self._busy = job
        self._conn.send((main, others, job.kind, job.state, job.prior_T_o_pallet))

    # --- the result thread -------------------------------------------------------------
    def _receive(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                with self._cv:
                    if not self._closed and self._error is None:
                        self._error = f"the tracking process ended (exit code {self._proc.exitcode})"
                return
            if msg[0] == "error":
                with self._cv:
                    self._error = msg[1]
                return
            _, est, err, compute, start_result = msg
            with self._cv:
                job = self._busy
            extra = job.extra() if job.extra is not None and err is None else None
            self._log_call(job, est, err)
            result = TrackingResult(job, est, err, self.clock(), compute, extra, start_result)
            with self._cv:
                self._done.append(result)
                self._busy = None
                if self._queued is not None and not self._closed:
                    job, self._queued = self._queued, None
                    self._send(job)

    def _log_call(self, job: TrackingJob, est, err) -> None:
        calls = getattr(self.tracker, "calls", None)  # a TrackerCallLog put there by a recorder
        if calls is None or (job.kind == "update" and err is not None):
            return
        from ..record.bag import TrackerCall

        stamp = float(job.state.stamp) if job.state.stamp is not None else float("nan")
        prior = None if job.prior_T_o_pallet is None else np.array(job.prior_T_o_pallet, dtype=np.float64)
        calls.append(TrackerCall(job.kind, stamp, job.state, prior, est if job.kind == "update" else None,
                                 err if job.kind == "start" else None))
