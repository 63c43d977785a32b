"""What every registration back end shares: its settings, its result, its correspondences."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..observability import DOF_NAMES

if TYPE_CHECKING:
    from ..reference import Reference

__all__ = ["REGISTRATION_TYPES", "RegistrationParams", "FitResiduals", "Registration", "nearest_correspondences"]

REGISTRATION_TYPES = ("GICP", "PLANE_ICP")


@dataclass(frozen=True)
class RegistrationParams:
    """Registration settings (metres, radians).

    ``locked_dofs``: pallet degrees of freedom held at the guess, named from
    :data:`DOF_NAMES` (only with ``PLANE_ICP``; empty = small_gicp's 6-DoF ``align``).
    ``coarse_max_correspondence`` / ``fine_max_correspondence``: correspondence radius of
    the two stages; ``robust_scale``: Geman-McClure scale of the fine stage and
    ``coarse_num_points``: points used in the coarse stage (0 = all) (constrained solver).
    ``rotation_epsilon``/``translation_epsilon``: stop when the last update is smaller than
    both; keep them far below the accuracy wanted.
    """

    registration_type: str = "PLANE_ICP"
    locked_dofs: tuple[str, ...] = ("y", "yaw")
    coarse_max_correspondence: float = 0.10
    fine_max_correspondence: float = 0.03
    robust_scale: float = 0.01
    coarse_num_points: int = 1500
    max_iterations: int = 50
    rotation_epsilon: float = math.radians(1e-3)
    translation_epsilon: float = 1e-5
    num_neighbors: int = 20
    num_threads: int = 2

    def __post_init__(self) -> None:
        if self.registration_type not in REGISTRATION_TYPES:
            raise ValueError(f"registration_type must be one of {REGISTRATION_TYPES}, got {self.registration_type!r}")
        unknown = set(self.locked_dofs) - set(DOF_NAMES)
        if unknown:
            raise ValueError(f"locked_dofs: unknown {sorted(unknown)}; choose from {DOF_NAMES}")
        if self.locked_dofs and self.registration_type != "PLANE_ICP":
            raise ValueError("locked_dofs need registration_type PLANE_ICP (the constrained solver is point-to-plane)")
        if len(set(self.locked_dofs)) >= 6:
            raise ValueError("locked_dofs: at least one degree of freedom must stay free")
        if not 0 < self.fine_max_correspondence <= self.coarse_max_correspondence:
            raise ValueError("need 0 < fine_max_correspondence <= coarse_max_correspondence")
        if self.max_iterations < 1 or self.num_neighbors < 5 or self.num_threads < 1 or not self.robust_scale > 0:
            raise ValueError("max_iterations >= 1, num_neighbors >= 5, num_threads >= 1, robust_scale > 0")
        if self.coarse_num_points < 0:
            raise ValueError("coarse_num_points >= 0")
        if not (self.rotation_epsilon > 0 and self.translation_epsilon > 0):
            raise ValueError("stop criteria must be > 0")

    @property
    def free_indices(self) -> np.ndarray:
        return np.array([i for i, n in enumerate(DOF_NAMES) if n not in self.locked_dofs])


@dataclass(frozen=True, eq=False)
class FitResiduals:
    """The fine stage's last linearization, for the integrity checks (pallet frame).

    ``points_P``: the matched measured points moved into the pallet frame by the solution;
    ``ref_index``: their nearest reference points; ``residuals``: signed point-to-plane
    distances (m); ``weights``: the robust weights the solver gave them; ``jacobian``: (m, 6)
    point-to-plane rows ``[(p x n)^T, n^T]`` (twist order ``DOF_NAMES``, pallet frame).
    """

    points_P: np.ndarray
    ref_index: np.ndarray
    residuals: np.ndarray
    weights: np.ndarray
    jacobian: np.ndarray


@dataclass(frozen=True, eq=False)
class Registration:
    """Result of registering a measured frame onto the reference.

    ``T_C_P``: estimated pallet pose in the current camera frame. ``information``: 6x6
    Gauss-Newton information at the solution for perturbations in the pallet's own frame,
    twist order :data:`DOF_NAMES` (constrained solver: robust-weighted point-to-plane, in
    "points' worth" per m^2/rad^2; small_gicp: its ``H`` moved into the pallet frame, in its
    own units). ``fitness``: share of measured points within ``fine_max_correspondence`` of
    a reference point; ``inlier_rmse``: RMS point-to-plane distance of those (m).
    ``converged``: the fine stage met the stop criteria within ``max_iterations``.
    ``reason``: why the back end gave up (None when it ran to the end). ``residuals``: the
    final linearization (None when the back end gave up).
    """

    T_C_P: np.ndarray
    converged: bool
    iterations: int
    fitness: float
    inlier_rmse: float
    information: np.ndarray
    num_measured: int
    reason: str | None = None
    residuals: FitResiduals | None = None


def nearest_correspondences(reference: "Reference", points_P: np.ndarray, max_distance: float, num_threads: int):
    """Nearest reference point of each (N, 3) point given in the pallet frame.

    Returns ``(ok, j, r)``: the mask of points with a neighbour within ``max_distance``,
    those neighbours' indices into the reference, and the signed point-to-plane residuals
    ``n_j . (p - q_j)`` of the matched points (m).
    """
    idx, sq = reference.tree.batch_knn_search(points_P, 1, num_threads=num_threads)
    idx = idx[:, 0].astype(np.int64)
    ok = (idx >= 0) & (sq[:, 0] <= max_distance * max_distance)
    j = idx[ok]
    r = np.einsum("ij,ij->i", points_P[ok] - reference.points_P[j], reference.normals_P[j])
    return ok, j, r
