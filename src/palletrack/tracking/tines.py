"""The fork's tines are not the pallet: keep their points out of what is registered.

While the pallet rides on the fork the tines move with it and do no harm; a pallet not
pushed fully onto the fork shows a stretch of tine between the heel and its near face, and
while the fork withdraws the tines slide out under a resting pallet. Points on them would
pull the pallet's estimate along with the fork (a false "drag"). :func:`off_tines` drops
points inside the tines' volume (grown by ``margin``), which is known from the fork's pose.
"""

from __future__ import annotations

import numpy as np

__all__ = ["off_tines"]


def off_tines(points_C: np.ndarray, T_C_fork: np.ndarray, length: float, width: float, thickness: float,
              spacing: float, margin: float = 0.01) -> np.ndarray:
    """Mask of the (N, 3) points (frame C) that lie outside both tines.

    The fork frame has its origin at the heel on the tines' top surface, x along the tines,
    the tines centred at y = +-spacing/2, ``thickness`` deep below z = 0.
    """
    R, t = T_C_fork[:3, :3], T_C_fork[:3, 3]
    p = (points_C - t) @ R  # into the fork frame
    along = (p[:, 0] > -margin) & (p[:, 0] < length + margin)
    height = (p[:, 2] > -thickness - margin) & (p[:, 2] < margin)
    side = np.abs(np.abs(p[:, 1]) - spacing / 2.0) < width / 2.0 + margin
    return ~(along & height & side)
