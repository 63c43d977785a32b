"""A sensor's frame and its chain, for :class:`~palletrack.tracking.multi.MultiSensorTracker`.

:class:`SensorFrame` (one sensor's cloud, the truck state at its stamp), the kinematics
seen from one sensor (:class:`SensorKinematics`), the visibility filter against a camera's
start image (:func:`seen_in_image`) and the small steps the multi-sensor tracker crops,
samples and judges with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..kinematics import ForkState, Sensor, TruckKinematics
from .crop import LoadExtent
from .estimate import TrackingEstimate
from .integrity import Integrity
from .observability import DOF_NAMES
from .sampling import crop, downsample, sample_crop_with_share

__all__ = ["SensorFrame", "SensorKinematics", "seen_in_image"]


@dataclass(frozen=True)
class SensorFrame:
    """One sensor's cloud (organized (H, W, 3) for a depth camera of its image size, or
    (N, 3)) in its own frame S, the truck state at its stamp and the stamp (s)."""

    sensor: str
    points: np.ndarray
    state: ForkState
    stamp: float = float("nan")

    @classmethod
    def of(cls, frame, state: ForkState) -> "SensorFrame":
        """From a :class:`~palletrack.tracking.Frame` and the truck state at its stamp."""
        return cls(frame.sensor, frame.points_C, state, frame.stamp)


class SensorKinematics(TruckKinematics):
    """The truck's kinematics with "the camera" (``T_o_rgbd``, ``T_C_fork``, ...) being
    ``sensor``, on whatever link it is mounted."""

    def __init__(self, kinematics: TruckKinematics, sensor: Sensor):
        super().__init__(kinematics.geometry, kinematics.pallet)
        self.sensor = sensor

    def T_o_rgbd(self, state: ForkState) -> np.ndarray:
        return self.sensor.T_o_S(self, state)

    T_o_C = T_o_rgbd


@dataclass(frozen=True)
class _Input:
    """One frame of an update and its chain: ``T_C_S`` (into the common frame C at the
    estimate's state) and ``T_S_fork`` (the tines, at the frame's own state)."""

    sensor: Sensor
    frame: SensorFrame
    T_C_S: np.ndarray
    T_S_fork: np.ndarray


class _Bundle(tuple):
    """The frames of one update (what :meth:`MultiSensorTracker._measure` crops)."""


def seen_in_image(points_S: np.ndarray, T_S0_S: np.ndarray, camera, depth0: np.ndarray, tolerance: float) -> np.ndarray:
    """Mask of the (N, 3) points (moved into the start camera frame by ``T_S0_S``, through
    the guessed pallet pose) that the start image could see: in view, and not more than
    ``tolerance`` behind its depth at their pixel (hidden behind other material then), nor
    in a pixel that returned nothing. One-sided: a point in front of the start depth
    contradicts the guess, and it is kept so that the fit can correct the guess.
    A depth camera low on the chassis sees new material as the pallet moves past it (into
    the pockets, round the load's edges); the reference never had it, and it must not pull
    the fit nor inflate the residual check."""
    p = points_S @ T_S0_S[:3, :3].T + T_S0_S[:3, 3]
    u, v, z = camera.project(p)
    with np.errstate(invalid="ignore"):
        ui, vi = np.round(u), np.round(v)
        inside = (z > 0) & (ui >= 0) & (ui < camera.width) & (vi >= 0) & (vi < camera.height)
    keep = np.zeros(p.shape[0], dtype=bool)
    idx = np.flatnonzero(inside)
    d0 = depth0[vi[idx].astype(np.intp), ui[idx].astype(np.intp)]
    with np.errstate(invalid="ignore"):
        keep[idx] = z[idx] <= d0 + tolerance  # not behind what the start image saw there (NaN: nothing seen)
    return keep


def _imprecise(estimate: TrackingEstimate, free: np.ndarray, max_pitch_std: float, max_z_std: float) -> str | None:
    """Why the fit's own precision cannot back it (None: it can): the standard deviation
    of pitch or height, from the registration's information at the solution scaled by its
    residual variance, above the limit. A sensor set that sees only vertical faces (a
    chassis camera alone: height slides along them) or a sparse, noisy LiDAR alone fits
    with a good fitness and a small residual, and is still no measurement of the pallet."""
    free = list(free)
    H = estimate.information[np.ix_(free, free)]
    try:
        cov = np.linalg.inv(H) * estimate.inlier_rmse**2
    except np.linalg.LinAlgError:
        return "degenerate information"
    out = []
    for name, limit, unit, scale in (("pitch", max_pitch_std, "deg", 180.0 / math.pi), ("z", max_z_std, "mm", 1000.0)):
        k = DOF_NAMES.index(name)
        if k not in free:
            continue
        std = math.sqrt(max(cov[free.index(k), free.index(k)], 0.0))
        if not std <= limit:
            out.append(f"{name} std {scale * std:.3g} {unit} > {scale * limit:.3g} {unit}")
    return "; ".join(out) or None


def _with_check(estimate: TrackingEstimate, check) -> TrackingEstimate:
    """``estimate`` with one more integrity check on record (its verdict re-summed; an
    invalid estimate stays invalid)."""
    integrity = Integrity.of(estimate.integrity.checks + (check,)) if estimate.integrity.checks else estimate.integrity
    if estimate.valid and not integrity.ok:
        return TrackingEstimate.invalid(f"integrity check failed: {integrity.reason}", **_numbers(estimate), integrity=integrity)
    return replace(estimate, integrity=integrity)


def _numbers(estimate: TrackingEstimate) -> dict:
    keys = ("T_C_correction", "fitness", "inlier_rmse", "iterations", "converged", "num_measured", "num_reference", "information")
    return {k: getattr(estimate, k) for k in keys}


def _latest(frames: list[SensorFrame]) -> SensorFrame:
    """The frame with the latest stamp (the first one when no stamp is known)."""
    stamped = [f for f in frames if math.isfinite(f.stamp)]
    return max(stamped, key=lambda f: f.stamp) if stamped else frames[0]


def _highest(extents: list[LoadExtent]) -> LoadExtent:
    """The highest load top any sensor measured (its ``top_seen`` and reason with it)."""
    return max(extents, key=lambda e: (e.top, e.top_seen))


def _to_C(points_S: np.ndarray, T_C_S: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(points_S @ T_C_S[:3, :3].T + T_C_S[:3, 3])


def _lidar_in_box(points: np.ndarray, box_S) -> np.ndarray:
    """The finite (N, 3) float64 points of an unorganized cloud inside the box (a LiDAR's
    body frame has no "in front of the camera")."""
    p = points.reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    return np.ascontiguousarray(p[box_S.contains(p)], dtype=np.float64)


def _crop(i: _Input, box_S) -> np.ndarray:
    if i.sensor.camera is None:
        return _lidar_in_box(i.frame.points, box_S)
    return crop(i.frame.points, box_S, i.sensor.camera)


def _sample(i: _Input, box_S, n: int, rng, denoise, oversample: float) -> tuple[np.ndarray, float]:
    if i.sensor.camera is None:
        return downsample(_lidar_in_box(i.frame.points, box_S), n, rng), float("nan")
    return sample_crop_with_share(i.frame.points, box_S, i.sensor.camera, n, rng, denoise, oversample)
