"""A camera frame as it reaches the tracker and the controller: points and a stamp."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Frame"]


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
