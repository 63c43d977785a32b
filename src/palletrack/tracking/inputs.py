"""Input checks: what a cloud or a truck state must look like when it enters the tracker.

A malformed input is the caller's programming error (a driver handing over the wrong
array, a state with NaNs), not a bad frame: it raises :class:`MalformedInput` (a
``ValueError``; :class:`MalformedInputType` is also a ``TypeError``), never an invalid
estimate. Catch :class:`MalformedInput` to tell a driver's bad frame from a bug in the
tracker, which raises anything else.
"""

from __future__ import annotations

import numpy as np

from ..kinematics import CameraIntrinsics, ForkState, se3

__all__ = [
    "MalformedInput",
    "MalformedInputType",
    "as_points",
    "check_pose",
    "check_state",
    "finite_points",
    "is_organized_for",
]


class MalformedInput(ValueError):
    """A cloud or state of the wrong shape, dtype or value range handed to the tracker."""


class MalformedInputType(MalformedInput, TypeError):
    """A cloud or state of the wrong type or dtype."""


def as_points(points_C: np.ndarray, name: str = "points_C") -> np.ndarray:
    """Check that a cloud is (N, 3) or organized (H, W, 3) float32/float64; return it."""
    if not isinstance(points_C, np.ndarray):
        raise MalformedInputType(f"{name}: expected a numpy array, got {type(points_C).__name__}")
    if points_C.dtype not in (np.float32, np.float64):
        raise MalformedInputType(f"{name}: expected float32 or float64, got {points_C.dtype}")
    if points_C.ndim not in (2, 3) or points_C.shape[-1] != 3:
        raise MalformedInput(f"{name}: expected shape (N, 3) or (H, W, 3), got {points_C.shape}")
    return points_C


def check_state(state: ForkState, name: str = "state") -> ForkState:
    """Check that a truck state is a finite :class:`ForkState`; return it."""
    if not isinstance(state, ForkState):
        raise MalformedInputType(f"{name}: expected ForkState, got {type(state).__name__}")
    if not state.is_finite():
        raise MalformedInput(f"{name}: non-finite fork state {state}")
    return state


def check_pose(T: np.ndarray, name: str) -> np.ndarray:
    """Check a 4x4 rigid transform handed to the tracker (:func:`se3.check_transform`);
    return it as float64."""
    if not isinstance(T, np.ndarray):
        raise MalformedInputType(f"{name}: expected a 4x4 numpy array, got {type(T).__name__}")
    try:
        return se3.check_transform(T, name)
    except ValueError as exc:
        raise MalformedInput(str(exc)) from exc


def finite_points(points_C: np.ndarray) -> np.ndarray:
    """(N, 3) float64 copy without NaN, inf and zero-depth (z <= 0) points."""
    p = as_points(points_C).reshape(-1, 3)
    keep = np.isfinite(p).all(axis=1) & (p[:, 2] > 0)
    return np.ascontiguousarray(p[keep], dtype=np.float64)


def is_organized_for(points_C: np.ndarray, camera: CameraIntrinsics | None) -> bool:
    """True for an organized (H, W, 3) cloud of ``camera``'s image size (the fast path)."""
    return camera is not None and points_C.ndim == 3 and points_C.shape[:2] == (camera.height, camera.width)
