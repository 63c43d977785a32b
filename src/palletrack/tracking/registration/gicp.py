"""small_gicp's own 6-DoF ``align`` (GICP or PLANE_ICP) onto the fixed reference.

The reference's KD-tree and normals/covariances are built once at ``start``; GICP also
estimates the measured frame's covariances each frame.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import small_gicp

from ...kinematics import se3
from ..observability import point_to_plane_jacobian
from .common import FitResiduals, Registration, RegistrationParams, nearest_correspondences

if TYPE_CHECKING:
    from ..reference import Reference

__all__ = ["register_small_gicp"]


def register_small_gicp(reference: "Reference", points_Ct: np.ndarray, T_P_Ct: np.ndarray, params: RegistrationParams) -> Registration:
    """Two stages of ``small_gicp.align`` from the guess ``T_P_Ct`` (coarse, then fine
    correspondence radius), to the tight stop criteria of ``params``."""
    source = small_gicp.PointCloud(np.ascontiguousarray(points_Ct, dtype=np.float64))
    if params.registration_type == "GICP":
        tree = small_gicp.KdTree(source, num_threads=params.num_threads)
        small_gicp.estimate_covariances(source, tree, num_neighbors=params.num_neighbors, num_threads=params.num_threads)
    T = np.array(T_P_Ct, dtype=np.float64)
    iterations = 0
    converged = True
    result = None
    for max_corr in (params.coarse_max_correspondence, params.fine_max_correspondence):
        result = small_gicp.align(
            reference.cloud,
            source,
            reference.tree,
            init_T_target_source=T,
            registration_type=params.registration_type,
            max_correspondence_distance=max_corr,
            num_threads=params.num_threads,
            max_iterations=params.max_iterations,
            rotation_epsilon=params.rotation_epsilon,
            translation_epsilon=params.translation_epsilon,
        )
        T = np.array(result.T_target_source)
        iterations += int(result.iterations)
        # Of the fine stage. small_gicp's Levenberg-Marquardt also stops, with converged
        # False, when no step lowers the error any more: at the optimum, to rounding (its
        # threaded sums make that vary from run to run). Stopping before the iteration cap
        # counts as converged; running into the cap does not.
        converged = bool(result.converged) or int(result.iterations) < params.max_iterations
    if not np.all(np.isfinite(T)):
        return Registration(T, False, iterations, 0.0, float("nan"), np.zeros((6, 6)), points_Ct.shape[0], reason="non-finite transform")
    u = points_Ct @ T[:3, :3].T + T[:3, 3]
    ok, j, r = nearest_correspondences(reference, u, params.fine_max_correspondence, params.num_threads)
    # small_gicp's H is for right perturbations of T_target_source, i.e. in the source frame
    # (Ct); move it to the pallet frame: xi_Ct = Ad(T_Ct_P) xi_P.
    T_C_P = se3.invert(T)
    Ad = se3.adjoint(T_C_P)
    return Registration(
        T_C_P=T_C_P,
        converged=converged,
        iterations=iterations,
        fitness=float(ok.mean()),
        inlier_rmse=float(np.sqrt(np.mean(r * r))) if r.size else float("nan"),
        information=Ad.T @ np.array(result.H) @ Ad,
        num_measured=points_Ct.shape[0],
        # small_gicp's own weights are not exposed: unit weights
        residuals=FitResiduals(u[ok], j, r, np.ones_like(r), point_to_plane_jacobian(u[ok], reference.normals_P[j])),
    )
