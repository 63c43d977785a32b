"""The fork's tines are not the pallet: keep their points out of what is registered.

While the pallet rides on the fork the tines move with it and do no harm; a pallet not
pushed fully onto the fork shows a stretch of tine between the heel and its near face, and
while the fork withdraws the tines slide out under a resting pallet. Points on them would
pull the pallet's estimate along with the fork (a false "drag"). :func:`off_tines` drops
points inside the tines' volume (grown by ``margin``), which is known from the fork's pose.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..kinematics import OrientedBox, se3

__all__ = ["tine_boxes", "off_tines"]


@lru_cache(maxsize=8)
def tine_boxes(length: float, width: float, thickness: float, spacing: float, margin: float = 0.01) -> tuple[OrientedBox, ...]:
    """The two tines as boxes in the fork frame (origin at the heel on the tines' top
    surface, x along the tines, the tines centred at y = +-spacing/2, ``thickness`` deep
    below z = 0), grown by ``margin``."""
    half = np.array([length / 2.0, width / 2.0, thickness / 2.0]) + margin
    return tuple(OrientedBox(se3.translation(length / 2.0, y, -thickness / 2.0), half, "fork") for y in (-spacing / 2.0, spacing / 2.0))


def off_tines(points_C: np.ndarray, T_C_fork: np.ndarray, length: float, width: float, thickness: float,
              spacing: float, margin: float = 0.01) -> np.ndarray:
    """Mask of the (N, 3) points (frame C) that lie outside both tines (:func:`tine_boxes`)."""
    inside = np.zeros(points_C.shape[0], dtype=bool)
    for box in tine_boxes(length, width, thickness, spacing, margin):
        inside |= box.expressed_in(T_C_fork, "C", check=False).contains(points_C)
    return ~inside
