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

__all__ = ["ScaledClock", "raise_loop_priority", "LOOP_NICE"]


#: nice value of the 50 Hz loops' threads: they need little CPU but need it on time
LOOP_NICE = -10


def raise_loop_priority(nice: int = LOOP_NICE) -> bool:
    """Run the calling thread (a 50 Hz loop) at nice value ``nice`` (< 0: before the
    machine's other work); threads it starts afterwards inherit it, so call it after the
    worker threads exist. Linux keeps a nice value per thread. Needs the privilege to lower
    a nice value (root, or CAP_SYS_NICE); returns whether it was granted."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except PermissionError:
        return False
    return True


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
