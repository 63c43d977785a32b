"""The pallet relative to the fork: the one definition of what the tracker estimates.

The tracker's estimate, the simulator's ground truth and the synthetic scenes' truth all
come from :func:`pallet_relative_to_fork`, so "relative tilt" means one thing everywhere:
the pitch (and roll) of the pallet's frame expressed in the fork's frame,
``se3.pitch(T_fork_pallet)``, with the tilt sign convention (positive: the pallet's far end
lies lower than the fork's line would put it). It equals the difference of the two pitches
in ``o`` only while neither body rolls or yaws.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import se3

__all__ = ["PalletFork", "pallet_relative_to_fork"]


@dataclass(frozen=True)
class PalletFork:
    """Where the pallet sits relative to the fork (radians, metres).

    - ``relative_tilt`` / ``relative_roll``: pitch / roll of ``T_fork_pallet``;
    - ``height_offset``: how far the pallet's top-surface centre sits above (along z of o)
      where the fork would carry it; ~0 while carried, grows once the pallet rests and the
      fork goes on down;
    - ``T_fork_pallet``: the pallet's pose in the fork frame.
    """

    relative_tilt: float
    relative_roll: float
    height_offset: float
    T_fork_pallet: np.ndarray = field(repr=False)


def pallet_relative_to_fork(T_o_fork: np.ndarray, T_o_pallet: np.ndarray, T_o_pallet_carried: np.ndarray) -> PalletFork:
    """The pallet at ``T_o_pallet`` against a fork at ``T_o_fork`` that would carry it at
    ``T_o_pallet_carried`` (all poses in o; any common frame works for the angles, but the
    height offset is taken along z of the frame given)."""
    T_fork_pallet = se3.invert(T_o_fork) @ T_o_pallet
    return PalletFork(
        relative_tilt=se3.pitch(T_fork_pallet),
        relative_roll=se3.roll(T_fork_pallet),
        height_offset=float(T_o_pallet[2, 3] - T_o_pallet_carried[2, 3]),
        T_fork_pallet=T_fork_pallet,
    )
