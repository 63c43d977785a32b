"""A camera frame as it reaches the tracker and the controller: points and a stamp; several
sensors' frames bundled into one (:class:`FrameBundler`)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = ["Frame", "FrameBundler"]


@dataclass(frozen=True)
class Frame:
    """One depth frame of one sensor.

    - ``points_C``: organized (H, W, 3) or flat (N, 3) points in the sensor's optical frame C
      (m), NaN where a pixel is invalid;
    - ``stamp``: the frame's capture time on the controller's monotonic clock (s); a driver
      that only knows the receive time gives that;
    - ``sensor``: the name of the sensor that took it; ``seq``: its frame counter;
    - ``others``: frames of other sensors delivered with it (each with its own stamp; empty
      for a single camera), for a tracker fed by several sensors.
    """

    points_C: np.ndarray
    stamp: float
    sensor: str = "camera"
    seq: int = 0
    others: tuple["Frame", ...] = ()


class FrameBundler:
    """Frames of several sensors as they arrive, bundled for a tracker fed by all of them:
    one home for the rule the simulator's rig and the truck's sources share.

    ``periods``: each sensor's frame period (s), in ``sensors:`` order (the first is the
    reference sensor). :meth:`add` takes the frames that arrived since the last call and
    returns the newest (on a tie the earliest in that order; None when none arrived) with
    every other sensor's newest frame in ``others`` while it is that sensor's newest: younger
    than ``hold`` periods of it at the main frame's stamp. So a 10 Hz LiDAR sweep goes with
    the three 30 Hz camera frames until the next sweep, and a sensor that stopped sending
    drops out when its next frame is overdue. ``hold``: 1 in the simulator (frames come on
    time), more on a truck, whose receive stamps jitter.

    A frame no newer than the last one handed over (a sensor's frame of the same instant
    that arrived later: on a truck each camera's frames come on their own) is kept to ride
    with the next, not handed over on its own: the controller would reject it as not newer."""

    def __init__(self, periods: dict[str, float], hold: float = 1.0):
        if not periods:
            raise ValueError("FrameBundler: no sensors")
        if not all(p > 0 for p in periods.values()) or not hold > 0:
            raise ValueError("FrameBundler: periods and hold must be > 0")
        self.periods = dict(periods)
        self.hold = hold
        self._order = {name: k for k, name in enumerate(periods)}
        self._delivered: dict[str, Frame] = {}
        self._last_stamp = float("-inf")

    def use_periods(self, periods: dict[str, float]) -> None:
        """Each sensor's frame period from now on (a truck's measured ones)."""
        self.periods.update(periods)

    def reset(self) -> None:
        self._delivered.clear()
        self._last_stamp = float("-inf")

    def add(self, frames) -> Frame | None:
        newest: dict[str, Frame] = {}
        for f in frames:  # in arrival order: a later frame of a sensor supersedes its earlier one
            if f.sensor not in self._order:
                raise ValueError(f"FrameBundler: a frame of sensor {f.sensor!r}, not one of {', '.join(self._order)}")
            newest[f.sensor] = f
        if not newest:
            return None
        self._delivered.update(newest)
        main = max(newest.values(), key=lambda f: (f.stamp, -self._order[f.sensor]))
        if main.stamp <= self._last_stamp:
            return None
        self._last_stamp = main.stamp
        others = [f for name, f in self._delivered.items()
                  if name != main.sensor and main.stamp - f.stamp < self.hold * self.periods[name] - 1e-6]
        return replace(main, others=tuple(sorted(others, key=lambda f: self._order[f.sensor])))
