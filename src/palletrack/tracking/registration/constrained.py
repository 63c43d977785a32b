"""Constrained point-to-plane Gauss-Newton: only the pallet's free degrees of freedom.

Point-to-plane residuals against the fixed reference's normals, nearest neighbours from
small_gicp's KD-tree of the reference (built once at ``start``), the update solved in
numpy over the free DoFs, expressed in the pallet's own frame. The locked ones (by default
the lateral slide y and yaw, which a view from above hardly observes and the fork's motion
never causes) stay at the lock reference.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ...kinematics import se3
from ..observability import point_to_plane_jacobian
from .common import FitResiduals, Registration, RegistrationParams, nearest_correspondences

if TYPE_CHECKING:
    from ..reference import Reference

__all__ = ["register_constrained"]


def _project_onto_free(D: np.ndarray, locked: frozenset[str]) -> np.ndarray:
    """``D = trans(x, y, z) @ rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)`` with the locked
    components set to zero."""
    yaw, pitch, roll = se3.euler_zyx(D)
    angles = {"yaw": yaw, "pitch": pitch, "roll": roll}
    for name in locked & angles.keys():
        angles[name] = 0.0
    t = [0.0 if name in locked else D[k, 3] for k, name in enumerate(("x", "y", "z"))]
    return se3.translation(*t) @ se3.rot_z(angles["yaw"]) @ se3.rot_y(angles["pitch"]) @ se3.rot_x(angles["roll"])


def register_constrained(
    reference: "Reference", points_Ct: np.ndarray, T_P_Ct: np.ndarray, T_Pref_Ct: np.ndarray, params: RegistrationParams
) -> Registration:
    """Point-to-plane Gauss-Newton on the free DoFs.

    ``T_P_Ct`` maps measured points into the reference's pallet coordinates; each step is a
    left perturbation in those coordinates (the pallet's own frame) over the free DoFs.
    After each step the pallet's pose relative to the lock reference (``T_Pref_Ct``, the
    prediction), ``D = T_Pref_P``, is projected back onto
    ``trans(x, y, z) @ rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)`` with the locked components
    zero, so that successive rotations about different axes cannot build up a locked
    component (rotations do not commute).

    Coarse stage: plain least squares within ``coarse_max_correspondence`` on the first
    ``coarse_num_points`` points (they are in random order), until the step is below 1 mm
    and 0.05 deg. Fine stage: all points within ``fine_max_correspondence``, Geman-McClure
    weights, until the step is below the stop criteria.
    """
    free = params.free_indices
    locked = frozenset(params.locked_dofs)
    num_measured = points_Ct.shape[0]
    T_ref = np.array(T_Pref_Ct, dtype=np.float64)
    T = se3.invert(_project_onto_free(T_ref @ se3.invert(T_P_Ct), locked)) @ T_ref
    iterations = 0
    coarse_points = points_Ct[: params.coarse_num_points] if params.coarse_num_points else points_Ct
    stages = (
        (coarse_points, params.coarse_max_correspondence, False, math.radians(0.05), 1e-3),
        (points_Ct, params.fine_max_correspondence, True, params.rotation_epsilon, params.translation_epsilon),
    )

    def failed(reason: str, fitness: float) -> Registration:
        return Registration(se3.invert(T), False, iterations, fitness, float("nan"), np.zeros((6, 6)), num_measured, reason=reason)

    for pts, max_corr, robust, eps_rot, eps_trans in stages:
        converged = False
        for _ in range(params.max_iterations):
            iterations += 1
            u = pts @ T[:3, :3].T + T[:3, 3]
            ok, j, r = nearest_correspondences(reference, u, max_corr, params.num_threads)
            if r.size < 3 * len(free):
                return failed(f"only {r.size} correspondences within {1000 * max_corr:.0f} mm", float(ok.mean()))
            w = 1.0 / (1.0 + (r / params.robust_scale) ** 2) ** 2 if robust else np.ones_like(r)
            u_ok = u[ok]
            J6 = point_to_plane_jacobian(u_ok, reference.normals_P[j])
            J = J6[:, free]
            Jw = J * w[:, None]
            try:
                x = -np.linalg.solve(Jw.T @ J, Jw.T @ r)
            except np.linalg.LinAlgError:
                return failed("singular normal equations", float(ok.mean()))
            xi = np.zeros(6)
            xi[free] = x
            d_rot = float(np.linalg.norm(xi[:3]))
            d_trans = float(np.linalg.norm(xi[3:]))
            if not np.isfinite(d_rot + d_trans):
                return failed("non-finite update", float(ok.mean()))
            step = se3.from_rt(se3.so3_exp(xi[:3]), xi[3:])
            D = _project_onto_free(T_ref @ se3.invert(step @ T), locked)  # T_Pref_P
            T = se3.invert(D) @ T_ref
            if d_rot < eps_rot and d_trans < eps_trans:
                converged = True
                break
    # the fine stage's last linearization: information for all six DoFs, fit quality
    return Registration(
        T_C_P=se3.invert(T),
        converged=converged,
        iterations=iterations,
        fitness=float(ok.mean()),
        inlier_rmse=float(np.sqrt(np.mean(r * r))),
        information=(J6 * w[:, None]).T @ J6,
        num_measured=num_measured,
        residuals=FitResiduals(u_ok, j, r, w, J6),
    )
