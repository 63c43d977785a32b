"""Tracking off the control loop: the 50 Hz loop never waits for ICP.

The controller hands each accepted frame, with the fork state at the frame's stamp, to a
:class:`TrackingRunner` and picks up finished results on later steps; it always knows a
result's age (``now - frame.stamp``). A runner works on one frame at a time. A frame that
arrives while it is busy waits in a single slot, and a newer frame replaces it (the stale
one is counted in ``dropped``): after a slow frame the tracker goes on with the newest frame,
never with a backlog.

Every runner shares the same two rules: :func:`supersede` (which job takes the waiting
slot) and :func:`run_job` (one job through the tracker); another runner (e.g. the deployed
tracking process, ``palletrack.deploy.tracking_process``) uses them too.

Two runners with that behaviour:

- :class:`ThreadedRunner` runs the tracker in a worker thread; a result becomes available
  when the computation has finished (the truck: real time, real compute).
- :class:`ScheduledRunner` runs the tracker at once but releases the result only at the
  time it would have been ready on the controller's clock: start time + ``latency_s``, or +
  the measured compute time when ``latency_s`` is None. A simulator uses it, so that its
  physics goes on while the estimate is "being computed" and a deadline miss shows.

Expected failures are results, not exceptions: a frame the tracker cannot start on
(:class:`ValueError`, e.g. too few points) gives ``error``; an update before a successful
start is not run. Anything else the tracker raises is a bug and propagates out of
``poll`` (the threaded runner re-raises the worker's exception in the caller).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, replace
from typing import Callable, Protocol

import numpy as np

from ..kinematics import ForkState
from ..tracking.estimate import TrackingEstimate
from ..tracking.frame import Frame
from ..tracking.multi import SensorFrame

__all__ = ["TrackingJob", "TrackingResult", "TrackingRunner", "ScheduledRunner", "ThreadedRunner", "TrackerLike", "run_job", "supersede"]


class TrackerLike(Protocol):
    """What a runner needs of a tracker (``palletrack.tracking.PalletTracker``)."""

    def start(self, points_C: np.ndarray, state: ForkState) -> object: ...

    def update(self, points_C: np.ndarray, state: ForkState, *, prior_T_o_pallet: np.ndarray | None = None) -> TrackingEstimate: ...


@dataclass(frozen=True)
class TrackingJob:
    """One frame to track: ``kind`` "start" keeps it as the reference, "update" estimates.

    ``state`` is the fork state at ``frame.stamp``; ``prior_T_o_pallet`` (update only) the
    predicted pallet pose in o when the pallet no longer rides on the fork; ``extra``: more
    work on the same frame, run after the tracker (e.g. measuring the landing surface), its
    return value in :attr:`TrackingResult.extra`; ``others``: the other sensors' frames
    (several sensors), each with the state at its stamp.
    """

    frame: Frame
    state: ForkState
    kind: str = "update"
    prior_T_o_pallet: np.ndarray | None = None
    extra: Callable[[], object] | None = None
    others: tuple[SensorFrame, ...] = ()

    def sensor_frames(self) -> list[SensorFrame]:
        """The job's frames for a multi-sensor tracker: its own first, then the others."""
        return [SensorFrame.of(self.frame, self.state), *self.others]


@dataclass(frozen=True)
class TrackingResult:
    """A finished job: ``estimate`` for an update, ``error`` when it could not run;
    ``ready_at`` on the controller's clock, ``compute_s`` wall time of the computation;
    ``started``: what the tracker's ``start`` returned (the pallet's placement on the fork)."""

    job: TrackingJob
    estimate: TrackingEstimate | None
    error: str | None
    ready_at: float
    compute_s: float
    extra: object | None = None
    started: object | None = None

    @property
    def frame_stamp(self) -> float:
        return self.job.frame.stamp


class TrackingRunner(Protocol):
    dropped: int

    def submit(self, job: TrackingJob, now: float) -> None: ...

    def poll(self, now: float) -> list[TrackingResult]: ...

    def close(self) -> None: ...


def supersede(queued: TrackingJob | None, job: TrackingJob) -> TrackingJob:
    """The job that takes the single slot when ``job`` arrives: a start that has not run yet
    is never lost -- the newer frame becomes the start."""
    if queued is not None and queued.kind == "start":
        return replace(job, kind="start", prior_T_o_pallet=None)
    return job


@dataclass(frozen=True)
class Started:
    """What a start gave (the pallet's placement) and notes on it for the event log (the
    load check's state, with several sensors)."""

    placement: object
    notes: tuple[str, ...] = ()

    def describe(self) -> str:
        head = self.placement.describe() if hasattr(self.placement, "describe") else ""
        return "; ".join(x for x in (head, *self.notes) if x)


def run_job(tracker: TrackerLike, job: TrackingJob, started: bool) -> tuple[TrackingEstimate | None, str | None, bool, float, object, object]:
    """Run one job through ``tracker``; ``started``: whether the tracker has started.

    Returns (estimate, error, started, compute seconds, extra, what start returned). A
    :class:`ValueError` from ``start`` becomes ``error``, an update before a start is not
    run; anything else the tracker raises propagates."""
    t0 = time.perf_counter()
    f = job.frame
    est, err, start_result = None, None, None
    # several sensors: a multi-sensor tracker takes the frames named by their sensors (a
    # frame of the single mast camera, "camera", goes through start/update as before)
    frames = job.sensor_frames() if hasattr(tracker, "update_frames") and (job.others or f.sensor != "camera") else None
    if job.kind == "start":
        try:
            if frames is None:
                start_result = tracker.start(f.points_C, job.state)
            else:
                placement = tracker.start_frames(frames)
                layer = getattr(tracker, "pallet_layer", None)  # the load check, when it is on
                start_result = Started(placement, (layer.describe(),) if layer is not None else ())
            started = True
        except ValueError as exc:  # too few points in the pallet's box, a bad first frame
            err, started = f"tracking could not start: {exc}", False
    elif not started:
        err = "tracking not started"
    elif frames is not None:
        est = tracker.update_frames(frames, prior_T_o_pallet=job.prior_T_o_pallet)
    elif job.prior_T_o_pallet is None:
        est = tracker.update(f.points_C, job.state)
    else:
        est = tracker.update(f.points_C, job.state, prior_T_o_pallet=job.prior_T_o_pallet)
    extra = job.extra() if job.extra is not None and err is None else None
    return est, err, started, time.perf_counter() - t0, extra, start_result


class ScheduledRunner:
    """Runs jobs at once, releases results at their modelled ready time (see module doc)."""

    def __init__(self, tracker: TrackerLike, latency_s: float | None = None):
        if latency_s is not None and not latency_s >= 0:
            raise ValueError(f"latency_s must be >= 0 or None, got {latency_s}")
        self.tracker = tracker
        self.latency_s = latency_s
        self.dropped = 0
        self._started = False
        self._free_at = -float("inf")
        self._queued: TrackingJob | None = None
        self._pending: list[TrackingResult] = []

    def _begin(self, job: TrackingJob, t_begin: float) -> None:
        est, err, self._started, compute, extra, start_result = run_job(self.tracker, job, self._started)
        latency = compute if self.latency_s is None else self.latency_s
        self._free_at = t_begin + latency
        self._pending.append(TrackingResult(job, est, err, self._free_at, compute, extra, start_result))

    def submit(self, job: TrackingJob, now: float) -> None:
        self._advance(now)
        if self._free_at <= now:
            self._begin(job, now)
            return
        if self._queued is not None:
            self.dropped += 1
        self._queued = supersede(self._queued, job)

    def _advance(self, now: float) -> None:
        if self._queued is not None and self._free_at <= now:
            job, self._queued = self._queued, None
            self._begin(job, self._free_at)

    def poll(self, now: float) -> list[TrackingResult]:
        self._advance(now)
        ready = [r for r in self._pending if r.ready_at <= now]
        self._pending = [r for r in self._pending if r.ready_at > now]
        return ready

    def close(self) -> None:
        pass


class ThreadedRunner:
    """Runs jobs in a worker thread; ``clock`` is the controller's monotonic clock."""

    def __init__(self, tracker: TrackerLike, clock: Callable[[], float] = time.monotonic):
        self.tracker = tracker
        self.clock = clock
        self.dropped = 0
        self._started = False
        self._cv = threading.Condition()
        self._queued: TrackingJob | None = None
        self._done: list[TrackingResult] = []
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._work, name="palletrack-tracking", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while True:
            with self._cv:
                while self._queued is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                job, self._queued = self._queued, None
            try:
                est, err, started, compute, extra, start_result = run_job(self.tracker, job, self._started)
            except BaseException as exc:  # re-raised in the control thread by poll()
                with self._cv:
                    self._error = exc
                return
            self._started = started
            with self._cv:
                self._done.append(TrackingResult(job, est, err, self.clock(), compute, extra, start_result))

    def submit(self, job: TrackingJob, now: float) -> None:
        with self._cv:
            if self._queued is not None:
                self.dropped += 1
            self._queued = supersede(self._queued, job)
            self._cv.notify()

    def poll(self, now: float) -> list[TrackingResult]:
        with self._cv:
            if self._error is not None:
                raise RuntimeError("the tracking thread failed") from self._error
            done, self._done = self._done, []
        return done

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=5.0)
