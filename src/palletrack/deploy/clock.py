"""The clock both deployment processes run on: the monotonic clock, optionally slowed down.

``rate_factor`` is simulated (or controller) seconds per wall-clock second: 1 is real
time; below 1 is slow motion, for a simulation that cannot keep up with the wall clock on
this machine. Both processes must then use the same factor: every period, timeout and
watchdog (the truck's 200 ms, the controller's stale timeout, the camera's age limits) is
counted on this clock, so slow motion stretches them all alike.
"""

from __future__ import annotations

import os
import select
import sys
import threading
import time
from typing import Callable

__all__ = ["ScaledClock", "lower_thread_priority"]


def lower_thread_priority(nice: int, thread: threading.Thread | None = None) -> None:
    """Give one thread (default: the calling one) a higher nice value (a lower priority)
    than the process's control loop, so that on busy CPUs the 50 Hz loop runs first. Linux
    keeps a nice value per thread, and threads it starts inherit it (small_gicp's OpenMP
    workers, say). Raising a nice value needs no privilege; elsewhere this does nothing."""
    tid = threading.get_native_id() if thread is None else thread.native_id
    if tid is None or not hasattr(os, "setpriority") or not sys.platform.startswith("linux"):
        return
    current = os.getpriority(os.PRIO_PROCESS, tid)
    os.setpriority(os.PRIO_PROCESS, tid, max(current, min(19, nice)))


class ScaledClock:
    """``now()`` in seconds and ``ns()`` in nanoseconds on the (scaled) monotonic clock."""

    def __init__(self, rate_factor: float = 1.0):
        if not 0.0 < rate_factor <= 1.0:
            raise ValueError(f"rate factor must lie in (0, 1], got {rate_factor}")
        self.rate_factor = rate_factor
        # scale from a fixed origin so that scaled times stay small and ordered
        self._origin_ns = time.monotonic_ns()

    def ns(self) -> int:
        dt = time.monotonic_ns() - self._origin_ns
        return self._origin_ns + (dt if self.rate_factor == 1.0 else int(dt * self.rate_factor))

    def now(self) -> float:
        return self.ns() * 1e-9

    def wall(self, seconds: float) -> float:
        """How long ``seconds`` on this clock take on the wall clock."""
        return seconds / self.rate_factor

    def sleep_until(self, t: float, fileno: int | None = None, on_readable: Callable[[], None] | None = None) -> None:
        """Sleep until ``now() >= t`` (returns at once if it already is). With ``fileno``,
        call ``on_readable()`` whenever it becomes readable meanwhile: a socket read as
        datagrams arrive gets them stamped on arrival, not at the next tick."""
        while True:
            dt = t - self.now()
            if dt <= 0:
                return
            if fileno is None:
                time.sleep(self.wall(dt))
                return
            ready, _, _ = select.select([fileno], [], [], self.wall(dt))
            if ready:
                on_readable()
