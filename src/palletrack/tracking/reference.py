"""The reference: the pallet as seen at ``start``, kept in the pallet's material frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import small_gicp

from ..kinematics import se3
from .observability import geometric_information
from .registration.common import RegistrationParams

__all__ = ["Reference", "build_reference"]


@dataclass(frozen=True, eq=False)
class Reference:
    """The pallet as seen at ``start``, built once per descent.

    ``points_P``/``normals_P``: reference points and unit normals in the pallet frame at
    start (P0, the pallet's material coordinates); ``tree``: small_gicp KD-tree over them;
    ``cloud``: the small_gicp cloud with normals and covariances (for ``small_gicp.align``);
    ``T_C0_P``: the pallet pose in the start frame; ``T_C0_fork``: the fork's;
    ``information``: :func:`~palletrack.tracking.observability.geometric_information` of
    the reference (twist order ``DOF_NAMES``, pallet frame).
    """

    points_P: np.ndarray
    normals_P: np.ndarray
    tree: small_gicp.KdTree
    cloud: small_gicp.PointCloud
    T_C0_P: np.ndarray
    T_C0_fork: np.ndarray
    information: np.ndarray

    def __len__(self) -> int:
        return self.points_P.shape[0]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo, hi) of the reference in the pallet frame."""
        return self.points_P.min(axis=0), self.points_P.max(axis=0)


def build_reference(points_C0: np.ndarray, T_C0_P: np.ndarray, T_C0_fork: np.ndarray, params: RegistrationParams) -> Reference:
    """Move the reference points into the pallet frame and build their KD-tree, normals and
    covariances (once per descent; ``params``: neighbours and threads)."""
    num_neighbors, num_threads = params.num_neighbors, params.num_threads
    points_P = np.ascontiguousarray(se3.transform_points(se3.invert(T_C0_P), points_C0))
    cloud = small_gicp.PointCloud(points_P)
    tree = small_gicp.KdTree(cloud, num_threads=num_threads)
    small_gicp.estimate_normals_covariances(cloud, tree, num_neighbors=num_neighbors, num_threads=num_threads)
    normals = np.ascontiguousarray(cloud.normals()[:, :3])
    for a in (points_P, normals):
        a.setflags(write=False)
    return Reference(
        points_P,
        normals,
        tree,
        cloud,
        np.array(T_C0_P, dtype=np.float64),
        np.array(T_C0_fork, dtype=np.float64),
        geometric_information(points_P, normals),
    )
