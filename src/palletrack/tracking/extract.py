"""From an estimated pallet pose to what the controller needs: tilt, roll and height
relative to the fork (:func:`palletrack.kinematics.pallet_relative_to_fork`, the one
definition the simulator's and the synthetic scenes' truth use too)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..kinematics import pallet_relative_to_fork, se3

__all__ = ["PalletMotion", "pallet_motion", "extract"]


@dataclass(frozen=True)
class PalletMotion:
    """What an estimated pallet pose means for the controller (radians, metres); see
    :func:`pallet_motion`."""

    relative_tilt: float
    pallet_tilt_change: float
    height_offset: float
    relative_roll: float
    T_fork_pallet: np.ndarray = field(repr=False)
    T_o_pallet: np.ndarray = field(repr=False)


def pallet_motion(
    T_C_pallet: np.ndarray, T_o_C: np.ndarray, T_C_fork: np.ndarray, T_fork_pallet: np.ndarray, pallet_pitch_start: float
) -> PalletMotion:
    """Pallet angles and height for a pallet pose in the current camera frame.

    Parameters
    ----------
    T_C_pallet : the (estimated) pallet pose in the current camera frame.
    T_o_C, T_C_fork : camera pose in o and fork pose in C now.
    T_fork_pallet : the carried pallet's top-surface centre in the fork frame (the gazing point).
    pallet_pitch_start : pitch of the pallet in o at ``start`` (rad).

    ``relative_tilt``/``relative_roll``/``height_offset``: :func:`pallet_relative_to_fork`
    of the pallet against the fork now; ``pallet_tilt_change``: the pallet's pitch in o minus
    ``pallet_pitch_start``.
    """
    T_o_fork = T_o_C @ T_C_fork
    T_o_pallet = T_o_C @ T_C_pallet
    rel = pallet_relative_to_fork(T_o_fork, T_o_pallet, T_o_fork @ T_fork_pallet)
    return PalletMotion(
        relative_tilt=rel.relative_tilt,
        pallet_tilt_change=se3.pitch(T_o_pallet) - pallet_pitch_start,
        height_offset=rel.height_offset,
        relative_roll=rel.relative_roll,
        T_fork_pallet=rel.T_fork_pallet,
        T_o_pallet=T_o_pallet,
    )


def extract(
    T_C_correction: np.ndarray,
    T_o_C: np.ndarray,
    T_C_fork: np.ndarray,
    T_fork_pallet: np.ndarray,
    pallet_pitch_start: float,
) -> PalletMotion:
    """:func:`pallet_motion` for a correction: ``T_C_correction`` is the motion in C that
    takes the fork-carried pallet ``T_C_fork @ T_fork_pallet`` onto the measured one."""
    return pallet_motion(T_C_correction @ T_C_fork @ T_fork_pallet, T_o_C, T_C_fork, T_fork_pallet, pallet_pitch_start)
