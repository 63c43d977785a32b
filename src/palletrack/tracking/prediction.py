"""Where the pallet should be in the current frame: the guess registration starts from.

- **Carried** (the default): the pallet moves rigidly with the fork since ``start``, so the
  reference moves by ``T_Ct_C0 = T_C_fork(t) @ inv(T_C_fork(0))`` (:func:`predict`; it
  covers the descent, the camera riding the inner mast and tilt changes), and the pallet's
  predicted pose is ``T_Ct_C0 @ T_C0_P``.
- **Resting** (a prior): the pallet lies on the surface, fixed in the world, while the fork
  withdraws; the caller gives its pose in frame o of the current state (the pose at the
  start of withdrawal, re-expressed through the odometry), and the prediction is that pose
  seen from the current camera.
"""

from __future__ import annotations

import numpy as np

from ..kinematics import se3

__all__ = ["predict", "predict_pallet"]


def predict(T_C0_fork: np.ndarray, T_Ct_fork: np.ndarray) -> np.ndarray:
    """``T_Ct_C0``: where the fork carries the reference (given in C0) in the current camera
    frame, from the fork's pose in the camera frame at ``start`` and now."""
    return T_Ct_fork @ se3.invert(T_C0_fork)


def predict_pallet(
    T_C0_fork: np.ndarray,
    T_C0_P: np.ndarray,
    T_C_fork: np.ndarray,
    T_o_C: np.ndarray,
    prior_T_o_pallet: np.ndarray | None = None,
) -> np.ndarray:
    """The predicted pallet pose ``T_C_P`` in the current camera frame.

    Without a prior: carried by the fork (``predict(T_C0_fork, T_C_fork) @ T_C0_P``). With
    ``prior_T_o_pallet`` (the pallet's pose in the current frame o): ``inv(T_o_C) @ prior``.
    """
    if prior_T_o_pallet is None:
        return predict(T_C0_fork, T_C_fork) @ T_C0_P
    return se3.invert(T_o_C) @ prior_T_o_pallet
