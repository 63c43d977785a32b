"""The surface the pallet will land on, measured before contact (pure numpy).

The mast camera sees the target surface around the carried pallet (a truck bed, a floor).
:func:`estimate_surface` looks at the points below the pallet's bottom and outside its
footprint, near the pallet, and finds up to ``max_planes`` planes in them by RANSAC (each
found plane's inliers are removed before looking for the next; steeper than
``max_slope_deg`` is a wall, not a surface). Of those, the **highest** under the pallet's
centre is the surface the pallet meets first (a bed above the ground, or the ground
itself); its least-squares fit on the inliers is the result.

Results: the surface's height under the pallet's centre, its pitch with the tilt sign
convention (negative when it rises away from the truck: an "up" surface needs a negative
fork tilt) and its roll, so that a controller can slow down before touchdown and pre-tilt
the fork to the surface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kinematics import se3

__all__ = ["SurfaceEstimate", "SurfaceParams", "estimate_surface"]


@dataclass(frozen=True)
class SurfaceParams:
    """Where to look (m): a band ``ring_m`` wide around the pallet's footprint (grown by
    ``gap_m``), from ``min_below_m`` under the pallet's bottom down to ``depth_m`` under it."""

    ring_m: float = 0.6
    gap_m: float = 0.08
    min_below_m: float = 0.02
    depth_m: float = 1.5
    inlier_m: float = 0.012
    min_points: int = 300
    max_points: int = 6000
    pixel_stride: int = 3
    max_planes: int = 3
    ransac_iterations: int = 60
    max_slope_deg: float = 15.0


@dataclass(frozen=True)
class SurfaceEstimate:
    """The landing surface in o (radians, metres); NaN and ``valid=False`` with a reason
    when it cannot be measured.

    - ``height``: z of the surface under the pallet's centre;
    - ``pitch`` / ``roll``: its inclination (tilt convention / about x of o);
    - ``clearance``: pallet bottom (at its centre) above that height;
    - ``num_points``, ``rmse``: of the fit.
    """

    valid: bool
    reason: str | None = None
    height: float = float("nan")
    pitch: float = float("nan")
    roll: float = float("nan")
    clearance: float = float("nan")
    num_points: int = 0
    rmse: float = float("nan")


def _fit(p: np.ndarray) -> tuple[np.ndarray, float]:
    """z = a + b x + c y; returns (a, b, c) and the RMS residual."""
    A = np.column_stack([np.ones(len(p)), p[:, 0], p[:, 1]])
    coef, *_ = np.linalg.lstsq(A, p[:, 2], rcond=None)
    r = p[:, 2] - A @ coef
    return coef, float(np.sqrt(np.mean(r**2)))


def estimate_surface(
    points_C: np.ndarray,
    T_o_C: np.ndarray,
    T_o_pallet: np.ndarray,
    pallet_size: tuple[float, float, float],
    params: SurfaceParams = SurfaceParams(),
    rng: np.random.Generator | None = None,
) -> SurfaceEstimate:
    """Fit the landing surface around a pallet at ``T_o_pallet`` (top-surface centre).

    ``points_C``: (H, W, 3) or (N, 3) points in the camera frame, NaN where invalid;
    ``T_o_C``: the camera in o; ``pallet_size``: length (x), width (y), height (m).
    """
    length, width, height = pallet_size
    rng = rng or np.random.default_rng(0)
    P = np.asarray(points_C).reshape(-1, 3)[:: params.pixel_stride].astype(np.float64)
    P = P[np.isfinite(P).all(axis=1)]
    if len(P) == 0:
        return SurfaceEstimate(valid=False, reason="no valid points")
    # select in the pallet's levelled frame: u, v along the pallet, z along o
    centre = T_o_pallet[:3, 3]
    yaw = se3.yaw(T_o_pallet)
    c, s = math.cos(yaw), math.sin(yaw)
    Po = se3.transform_points(T_o_C, P)
    d = Po - centre
    u = c * d[:, 0] + s * d[:, 1]
    v = -s * d[:, 0] + c * d[:, 1]
    bottom = -height  # the pallet's bottom relative to its top-surface centre (level)
    hx, hy = length / 2 + params.gap_m, width / 2 + params.gap_m
    near = (np.abs(u) <= hx + params.ring_m) & (np.abs(v) <= hy + params.ring_m)
    outside = (np.abs(u) > hx) | (np.abs(v) > hy)
    below = (d[:, 2] < bottom - params.min_below_m) & (d[:, 2] > bottom - params.depth_m)
    cand = Po[near & outside & below]
    if len(cand) < params.min_points:
        return SurfaceEstimate(valid=False, reason=f"{len(cand)} points around and below the pallet, need {params.min_points}")
    if len(cand) > params.max_points:
        cand = cand[rng.choice(len(cand), params.max_points, replace=False)]
    best: tuple[float, np.ndarray, float, int] | None = None  # (height under centre, coef, rmse, n)
    rest = cand
    max_slope = math.tan(math.radians(params.max_slope_deg))
    for _ in range(params.max_planes):
        if len(rest) < params.min_points:
            break
        inl = _ransac(rest, params, rng, max_slope)
        if inl is None:
            break
        coef, rmse = _fit(rest[inl])
        h = float(coef[0] + coef[1] * centre[0] + coef[2] * centre[1])
        if best is None or h > best[0]:
            best = (h, coef, rmse, int(inl.sum()))
        rest = rest[~inl]
    if best is None:
        return SurfaceEstimate(valid=False, reason="no plane with enough points below the pallet")
    surf_h, (a, b, cy), rmse, n = best
    return SurfaceEstimate(
        valid=True,
        height=surf_h,
        pitch=-math.atan(b),
        roll=math.atan(cy),
        clearance=float(centre[2] - height - surf_h),
        num_points=n,
        rmse=rmse,
    )


def _ransac(p: np.ndarray, params: SurfaceParams, rng: np.random.Generator, max_slope: float) -> np.ndarray | None:
    """Inlier mask of the best near-horizontal plane z = a + b x + c y, or None."""
    n = len(p)
    k = params.ransac_iterations
    idx = rng.integers(0, n, size=(k, 3))
    A = np.stack([np.ones((k, 3)), p[idx, 0], p[idx, 1]], axis=-1)  # (k, 3, 3)
    ok = np.abs(np.linalg.det(A)) > 1e-6
    if not ok.any():
        return None
    coef = np.linalg.solve(A[ok], p[idx[ok], 2][..., None])[..., 0]  # (k', 3)
    flat = np.hypot(coef[:, 1], coef[:, 2]) <= max_slope
    if not flat.any():
        return None
    coef = coef[flat]
    resid = np.abs(p[:, 2][None, :] - (coef[:, :1] + coef[:, 1:2] * p[:, 0][None, :] + coef[:, 2:3] * p[:, 1][None, :]))
    counts = (resid <= params.inlier_m).sum(axis=1)
    i = int(np.argmax(counts))
    if counts[i] < params.min_points:
        return None
    return resid[i] <= params.inlier_m
