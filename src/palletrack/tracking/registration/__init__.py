"""Registration of a measured frame onto the fixed reference: two back ends, one entry.

- **constrained point-to-plane** (:mod:`.constrained`; ``registration_type="PLANE_ICP"``
  with ``locked_dofs``, the default ``("y", "yaw")``);
- **small_gicp 6-DoF** (:mod:`.gicp`; ``locked_dofs=()``, ``"GICP"`` or ``"PLANE_ICP"``).

Both run two stages (a wide correspondence radius to pull in from the guess, then a tight
one) to tight stop criteria. :func:`register` picks the back end from the params.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ...kinematics import se3
from .common import REGISTRATION_TYPES, FitResiduals, Registration, RegistrationParams, nearest_correspondences
from .constrained import register_constrained
from .gicp import register_small_gicp

if TYPE_CHECKING:
    from ..reference import Reference

__all__ = ["REGISTRATION_TYPES", "FitResiduals", "Registration", "RegistrationParams", "nearest_correspondences", "register"]


def register(
    reference: "Reference",
    points_Ct: np.ndarray,
    T_C_P_guess: np.ndarray,
    params: RegistrationParams,
    T_C_P_locked: np.ndarray | None = None,
) -> Registration:
    """Register measured points (current camera frame) onto the fixed reference.

    Starts from a guess of the pallet's pose in the current frame ``T_C_P_guess`` (the
    prediction, or the last estimate). With ``params.locked_dofs``, the locked components
    of the pallet's pose relative to ``T_C_P_locked`` (default: the guess; the tracker
    passes the prediction) stay zero. Returns the estimated pallet pose ``T_C_P`` and
    quality figures.
    """
    if points_Ct.ndim != 2 or points_Ct.shape[1] != 3 or points_Ct.shape[0] == 0:
        raise ValueError(f"points_Ct: expected a non-empty (N, 3) array, got {points_Ct.shape}")
    T_P_Ct = se3.invert(T_C_P_guess)
    if params.locked_dofs:
        T_Pref_Ct = T_P_Ct if T_C_P_locked is None else se3.invert(T_C_P_locked)
        return register_constrained(reference, points_Ct, T_P_Ct, T_Pref_Ct, params)
    return register_small_gicp(reference, points_Ct, T_P_Ct, params)
