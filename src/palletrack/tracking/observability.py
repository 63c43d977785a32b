"""How well a set of surface points pins each degree of freedom (point-to-plane information).

Twist order everywhere in the tracker (:data:`DOF_NAMES`): rotation about x, y, z of the
pallet (roll, pitch, yaw), then translation along x, y, z. Moving an information matrix
between frames takes :func:`palletrack.kinematics.se3.adjoint`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DOF_NAMES", "point_to_plane_jacobian", "geometric_information"]

DOF_NAMES = ("roll", "pitch", "yaw", "x", "y", "z")


def point_to_plane_jacobian(p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(m, 6) rows ``[(p x n)^T, n^T]``: derivative of ``n . (exp(xi) p - q)`` at xi = 0."""
    J = np.empty((p.shape[0], 6))
    J[:, 0] = p[:, 1] * n[:, 2] - p[:, 2] * n[:, 1]
    J[:, 1] = p[:, 2] * n[:, 0] - p[:, 0] * n[:, 2]
    J[:, 2] = p[:, 0] * n[:, 1] - p[:, 1] * n[:, 0]
    J[:, 3:] = n
    return J


def geometric_information(points_b: np.ndarray, normals_b: np.ndarray) -> np.ndarray:
    """Point-to-plane information ``sum J^T J``, ``J = [(p x n)^T, n^T]`` (6x6, twist order
    :data:`DOF_NAMES`) of surface points with unit normals, both in frame b.

    Its translation block counts "points' worth" of constraint along each axis (a horizontal
    plane of N points gives N along z and 0 along x and y); with independent noise sigma
    along the normals, a degree of freedom's standard deviation is about
    ``sigma * sqrt((info^-1)_ii)`` (rad or m).
    """
    J = point_to_plane_jacobian(points_b, normals_b)
    return J.T @ J
