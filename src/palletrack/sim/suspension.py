"""The truck bed's suspension: a torsional spring and damper on the bed's hinge.

The spring is solved from two equilibria (the bed with its loads, and with our pallet
too); the damper from the compiled model's inertia about the hinge.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from ..config import ConfigError
from ..kinematics import se3
from .layout import GRAVITY, SurfaceLayout
from .names import require_id

__all__ = ["gravity_torque", "bed_spring", "bed_damping"]


def gravity_torque(q: float, masses: np.ndarray, coms_bed: np.ndarray) -> float:
    """Gravity torque about +y of the hinge (N m) at hinge angle q of CoMs given in the bed frame."""
    R = se3.rot_y(q)[:3, :3]
    x_W = (coms_bed @ R.T)[:, 0]
    return float(GRAVITY * np.sum(masses * x_W))


def bed_spring(
    q_loaded: float,
    q_with_pallet: float,
    masses: np.ndarray,
    coms_bed: np.ndarray,
    pallet_mass: float,
    pallet_com_bed: np.ndarray,
) -> tuple[float, float]:
    """Torsional spring ``(stiffness N m/rad, springref rad)`` that holds the bed at
    ``q_loaded`` with ``masses`` (the bed and its loads, CoMs in the bed frame) and at
    ``q_with_pallet`` once ``pallet_mass`` is added at ``pallet_com_bed``.

    Equilibrium: ``k (q - q_ref) = tau_gravity(q)`` at both angles (exact, angles included).
    """
    tau_a = gravity_torque(q_loaded, masses, coms_bed)
    tau_b = gravity_torque(
        q_with_pallet, np.append(masses, pallet_mass), np.vstack([coms_bed, pallet_com_bed[None]])
    )
    k = (tau_b - tau_a) / (q_with_pallet - q_loaded)
    if not k > 0:
        raise ConfigError(["sim.bed: the loads and angles ask for a non-positive spring stiffness"])
    q_ref = q_loaded - tau_a / k
    return float(k), float(q_ref)


# --------------------------------------------------------------------------------------
# builder


def bed_damping(model: mujoco.MjModel, surface: SurfaceLayout, ratio: float) -> float:
    """Damper (N m s/rad) for the given damping ratio, from the bed's inertia about its hinge
    (bed and its loads, as compiled)."""
    data = mujoco.MjData(model)
    jid = require_id(model, mujoco.mjtObj.mjOBJ_JOINT, "bed")
    data.qpos[model.jnt_qposadr[jid]] = surface.bed_q0
    mujoco.mj_forward(model, data)
    M = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, M)
    dof = model.jnt_dofadr[jid]
    return 2.0 * ratio * math.sqrt(surface.stiffness * M[dof, dof])
