"""The tracker's load beside the 50 Hz link loop, for ``bench/link.py --track-hz``.

The real :class:`~palletrack.tracking.PalletTracker` (configured as ``palletrack run`` makes
it) tracks a scripted descent of synthetic 640x576 frames (``palletrack.synthetic``, the
carton pallet, 2 mm noise), over and over (``start`` on the first frame, ``update`` on the
others), fed at ``rate_hz`` -- or as fast as it can, if an update takes longer. Where:

- ``thread``: in a worker thread of the controller's process, as ``palletrack run`` runs it
  (:class:`~palletrack.control.ThreadedRunner`): it shares the GIL with the link loop;
- ``process``: in a worker process started with ``spawn``; each frame is copied into one
  shared-memory slot (``multiprocessing.shared_memory``), the worker is told its index over a
  pipe and answers with the estimate's two numbers. The loop's process only copies and waits.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import threading
import time
from multiprocessing import shared_memory

import numpy as np


def render_descent(n: int):
    """``n`` frames of a descent at 30 Hz: (points (n, H, W, 3) float64, fork states)."""
    from palletrack.config import load_config
    from palletrack.kinematics import make_kinematics
    from palletrack.synthetic import DepthNoise, descent_sequence, make_synthetic_camera, pallet_model

    cfg = load_config()
    kin = make_kinematics(cfg)
    p = cfg.pallet
    model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="carton")
    cam = make_synthetic_camera(cfg, DepthNoise(sigma_m=0.002), seed=1)
    frames = list(descent_sequence(kin, cam, model, p.height_m, start_height=1.2, descent=(n - 1) * 0.05 / 30.0,
                                   speed=0.05, rate_hz=30.0, landing_fraction=0.2, settle_descent=0.06,
                                   surface_pitch=math.radians(-3.0)))
    return np.stack([f.points_C for f in frames]), [f.state for f in frames]


def _track(tracker, points, state, first: bool) -> tuple[float, float]:
    if first:
        tracker.start(points, state)
        return math.nan, math.nan
    est = tracker.update(points, state)
    return est.relative_tilt, est.height_offset


def _worker(shm_name: str, shape, states, conn) -> None:
    """The tracking process: frame index in, (relative tilt, height offset) out."""
    from palletrack.config import load_config
    from palletrack.tracking import make_tracker

    tracker = make_tracker(load_config())
    shm = shared_memory.SharedMemory(name=shm_name)
    try:
        slot = np.ndarray(shape, dtype=np.float64, buffer=shm.buf)
        conn.send("ready")
        while True:
            k = conn.recv()
            if k is None:
                return
            conn.send(_track(tracker, slot, states[k], k == 0))
    finally:
        shm.close()


class TrackingLoad:
    """Tracks ``points``/``states`` in a loop at up to ``rate_hz``, in a ``thread`` or a ``process``."""

    def __init__(self, points: np.ndarray, states, rate_hz: float, where: str):
        self.points, self.states, self.rate_hz, self.where = points, states, rate_hz, where
        self.update_s: list[float] = []  # wall time of each update, as the feeder saw it
        self._stop = threading.Event()
        self._proc = self._shm = self._conn = None
        if where == "process":
            shape = points.shape[1:]
            self._shm = shared_memory.SharedMemory(create=True, size=int(np.prod(shape)) * 8)
            self._slot = np.ndarray(shape, dtype=np.float64, buffer=self._shm.buf)
            self._conn, child = mp.Pipe()
            self._proc = mp.get_context("spawn").Process(target=_worker, args=(self._shm.name, shape, states, child),
                                                         daemon=True)
            self._proc.start()
            if self._conn.recv() != "ready":
                raise RuntimeError("the tracking process did not start")
        else:
            from palletrack.config import load_config
            from palletrack.tracking import make_tracker

            self._tracker = make_tracker(load_config())
        self._thread = threading.Thread(target=self._feed, name="tracking-load", daemon=True)

    def start(self) -> "TrackingLoad":
        self._thread.start()
        return self

    def _one(self, k: int) -> None:
        if self._proc is None:
            _track(self._tracker, self.points[k], self.states[k], k == 0)
        else:
            self._slot[...] = self.points[k]
            self._conn.send(k)
            self._conn.recv()

    def _feed(self) -> None:
        period, k = 1.0 / self.rate_hz, 0
        next_t = time.monotonic()
        while not self._stop.is_set():
            t0 = time.perf_counter()
            self._one(k)
            if k > 0:
                self.update_s.append(time.perf_counter() - t0)
            k = (k + 1) % len(self.states)
            next_t = max(next_t + period, time.monotonic())  # late: at once, no catch-up burst
            time.sleep(max(0.0, next_t - time.monotonic()))

    def close(self) -> dict:
        """Stop; what the tracking achieved."""
        self._stop.set()
        self._thread.join(timeout=10.0)
        if self._proc is not None:
            self._conn.send(None)
            self._proc.join(timeout=10.0)
            self._shm.close()
            self._shm.unlink()
        u = np.array(self.update_s) * 1e3
        return {"where": self.where, "rate_hz_asked": self.rate_hz, "updates": int(u.size),
                "update_ms": {"median": round(float(np.median(u)), 1), "p99": round(float(np.percentile(u, 99)), 1),
                              "max": round(float(u.max()), 1)} if u.size else None}
