"""SE(3) helpers: the one place that owns the transform convention.

Convention
----------
``T_a_b`` is the 4x4 float64 pose of frame ``b`` expressed in frame ``a``; it maps
points given in ``b`` to ``a``: ``p_a = T_a_b @ p_b``. Inner names cancel, so a chain
can be checked by eye: ``T_o_C = T_o_rch @ T_rch_inr @ T_inr_C``.

Point arrays are (N, 3) and named by their frame (``points_C``, ``points_o``).

Frames used across palletrack
-----------------------------
- ``o``: chassis origin, on the ground below the mast base: x forward, y left, z up.
- ``rch``: reach carriage (moves along x of ``o``).
- ``inr``: inner mast (moves along z of ``rch``; it carries the camera).
- ``hgt``: fork carriage at the tilt hinge (moves along z of ``rch``).
- ``tilt``: the fork after the tilt rotation about the hinge (same as ``fork``
  up to a constant offset: ``fork`` sits at the heel on the tines' top surface).
- ``pallet``: centre of the pallet's top surface when carried on the fork.
- ``C``: camera optical frame: x right, y down, z forward (along the view).

Tilt and pitch
--------------
``pitch(R)`` is the rotation about +y. Because y points left, a *positive* pitch turns
+x (forward) towards -z: the fork tips go down. A surface that rises away from the truck
has a negative pitch. Units: metres and radians everywhere in the code.

Checks happen at the library's entry points (:func:`check_transform`); the hot loops
use the unchecked helpers.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "check_transform",
    "compose",
    "invert",
    "from_rt",
    "translation",
    "rot_x",
    "rot_y",
    "rot_z",
    "transform_points",
    "pitch",
    "roll",
    "yaw",
    "rotation_angle",
    "skew",
    "so3_exp",
    "adjoint",
    "euler_zyx",
    "random_transform",
]


def check_transform(T: np.ndarray, name: str = "T", atol: float = 1e-6) -> np.ndarray:
    """Validate a 4x4 rigid transform and return it as float64.

    Raises ``ValueError`` naming ``name`` when the shape is wrong, an entry is not
    finite, the last row is not [0 0 0 1] or the rotation is not orthonormal with
    determinant +1.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name}: expected a 4x4 transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: transform has non-finite entries")
    if not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0), atol=atol):
        raise ValueError(f"{name}: last row must be [0 0 0 1], got {T[3]}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=atol) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: rotation part is not a proper orthonormal matrix")
    return T


def compose(*transforms: np.ndarray) -> np.ndarray:
    """Product of transforms, left to right: ``compose(T_a_b, T_b_c) == T_a_c``."""
    out = np.eye(4)
    for T in transforms:
        out = out @ T
    return out


def invert(T_a_b: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform: returns ``T_b_a``."""
    R = T_a_b[:3, :3]
    t = T_a_b[:3, 3]
    T_b_a = np.eye(4)
    T_b_a[:3, :3] = R.T
    T_b_a[:3, 3] = -R.T @ t
    return T_b_a


def from_rt(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """4x4 transform from a 3x3 rotation and a 3-vector translation (either may be None)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def translation(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    return from_rt(None, (x, y, z))


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    T = np.eye(4)
    T[i, i] = c
    T[i, j] = -s
    T[j, i] = s
    T[j, j] = c
    return T


def rot_x(angle: float) -> np.ndarray:
    """Rotation by ``angle`` (rad) about +x, as a 4x4 transform."""
    return _rot(0, angle)


def rot_y(angle: float) -> np.ndarray:
    """Rotation by ``angle`` (rad) about +y, as a 4x4 transform (positive: +x tips down)."""
    return _rot(1, angle)


def rot_z(angle: float) -> np.ndarray:
    """Rotation by ``angle`` (rad) about +z, as a 4x4 transform."""
    return _rot(2, angle)


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Map (N, 3) points from frame b to frame a."""
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def _R(T_or_R: np.ndarray) -> np.ndarray:
    return T_or_R[:3, :3]


def pitch(T_or_R: np.ndarray) -> float:
    """Rotation about +y (rad), positive when the body's +x points down.

    Uses the paper's extraction: ``atan2(e_x^T R e_z, e_z^T R e_z)``, which for a rotation
    ``rot_y(a) @ rot_x(b)`` returns ``a`` exactly (roll does not leak into pitch).
    """
    R = _R(T_or_R)
    return float(np.arctan2(R[0, 2], R[2, 2]))


def roll(T_or_R: np.ndarray) -> float:
    """Rotation about the body's +x after pitch (rad): ``R = rot_y(pitch) @ rot_x(roll)``.

    Positive roll lifts the body's left side (+y) up.
    """
    R = _R(T_or_R)
    return float(np.arcsin(np.clip(-R[1, 2], -1.0, 1.0)))


def yaw(T_or_R: np.ndarray) -> float:
    """Heading of the body's +x projected on the ground plane (rad, about +z)."""
    R = _R(T_or_R)
    return float(np.arctan2(R[1, 0], R[0, 0]))


def rotation_angle(T_or_R: np.ndarray) -> float:
    """Angle (rad) of the rotation part, in [0, pi]."""
    R = _R(T_or_R)
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def euler_zyx(T_or_R: np.ndarray) -> tuple[float, float, float]:
    """``(yaw, pitch, roll)`` with ``R = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)``.

    For a rotation without yaw, ``pitch`` and ``roll`` equal :func:`pitch` and :func:`roll`.
    """
    R = _R(T_or_R)
    p = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    return float(np.arctan2(R[1, 0], R[0, 0])), p, float(np.arctan2(R[2, 1], R[2, 2]))


# --- Lie-group helpers; twists are ordered [rotation; translation] --------------------
def skew(w: np.ndarray) -> np.ndarray:
    """3x3 cross-product matrix: ``skew(w) @ v == np.cross(w, v)``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """3x3 rotation by the rotation vector ``w`` (axis * angle, rad): Rodrigues' formula."""
    theta = float(np.linalg.norm(w))
    K = skew(w)
    if theta < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + (np.sin(theta) / theta) * K + ((1.0 - np.cos(theta)) / theta**2) * (K @ K)


def adjoint(T_a_b: np.ndarray) -> np.ndarray:
    """6x6 adjoint for twists ``[rotation; translation]``: a perturbation ``exp(xi_b)`` in
    frame b equals ``exp(adjoint(T_a_b) @ xi_b)`` in frame a (``T_a_b exp(xi_b) T_b_a``)."""
    R = T_a_b[:3, :3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[3:, :3] = skew(T_a_b[:3, 3]) @ R
    return Ad


def random_transform(
    rng: np.random.Generator, max_angle: float = np.pi, max_translation: float = 1.0
) -> np.ndarray:
    """A random rigid transform (axis uniform on the sphere, angle uniform up to ``max_angle``)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = rng.uniform(0.0, max_angle)
    t = rng.uniform(-max_translation, max_translation, size=3)
    return from_rt(so3_exp(angle * axis), t)
