"""Where to look for the pallet: the crop boxes and what the start frame could see.

- At ``start`` the tracker looks into the pallet's *column*: its footprint grown by a
  margin, from just under the deck's top surface up to ``column_height`` above it. With
  ``adaptive`` cropping (the default) it measures how far the load reaches up in that
  column (:func:`measure_load_extent`) and keeps the pallet and its load up to that height
  plus ``load_margin`` as the reference; otherwise up to the fixed ``above_top``.
- At ``update`` it crops the reference's footprint grown by ``track_margin``, from the
  reference's lowest point to its top plus ``track_margin`` (:func:`tracking_box`), placed
  at the guessed pallet pose; it never grows downwards, so the floor stays out.
- The reference holds only what the start camera saw. A load whose top was closer to the
  camera than its minimum range has no top in the reference; as the fork goes down the
  camera (on the inner mast, half the fork's travel) sees more of it. Measured points of
  material the start camera could not have seen are dropped before registration
  (:func:`seen_at_start`), so that they cannot pull the fit.

Every function takes one sensor's frame and pose; several sensors would each crop their
own frame with their own pose and range and hand the points on together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinematics import CameraIntrinsics, OrientedBox, se3
from .sampling import DenoiseParams

__all__ = ["CropSettings", "LoadExtent", "measure_load_extent", "tracking_box", "seen_at_start"]


@dataclass(frozen=True)
class CropSettings:
    """Where to look for the pallet (m).

    At ``start``: the pallet's column, its footprint grown by ``margin``, from
    ``below_top`` under the carried pallet's top surface up to ``column_height`` over it
    (``adaptive``: the load's measured top plus ``load_margin`` is kept) or to ``above_top``
    (not ``adaptive``: a fixed height). At ``update``: :func:`tracking_box` with
    ``track_margin``. ``denoise``: edge-aware smoothing of organized clouds (None: off).
    ``range_margin``: measured points whose material lay closer than the camera's minimum
    range plus this at ``start`` are dropped (:func:`seen_at_start`).
    """

    above_top: float
    below_top: float
    margin: float
    track_margin: float
    denoise: DenoiseParams | None = DenoiseParams()
    adaptive: bool = True
    column_height: float = 2.5
    load_margin: float = 0.05
    range_margin: float = 0.02

    def __post_init__(self) -> None:
        if self.adaptive and not (self.column_height > 0 and self.load_margin >= 0):
            raise ValueError("CropSettings: column_height > 0 and load_margin >= 0 for adaptive cropping")
        if self.range_margin < 0:
            raise ValueError("CropSettings: range_margin >= 0")


@dataclass(frozen=True)
class LoadExtent:
    """How far the load reaches above the deck's top surface, measured at ``start`` (m).

    - ``top``: height above the deck's top surface below which 99.8 % of the column's
      points lie (0 for a bare pallet; the deck's own points count);
    - ``top_seen``: False when the highest part the camera sees is cut off, by its minimum
      range (the load's top is closer to the camera than that) or by the column's top; the
      true top is then higher than ``top`` and ``reason`` says which;
    - ``num_points``: valid points found in the column.
    """

    top: float
    top_seen: bool
    num_points: int
    reason: str | None = None


#: Share of the points within ``_TOP_BAND`` of the top that must sit at the camera's minimum
#: range (within the band) for the top to count as cut off by it.
_CUT_SHARE = 0.3
_TOP_BAND = 0.05
_TOP_QUANTILE = 0.998


def measure_load_extent(
    points_C: np.ndarray, T_C_P: np.ndarray, column_height: float, camera: CameraIntrinsics | None
) -> LoadExtent:
    """The load's extent from the (N, 3) valid points of the pallet's column, in the camera
    frame, for the pallet pose ``T_C_P`` (top-surface centre, z up).

    The top is a high quantile of the points' heights in the pallet frame, so a few stray
    returns do not raise it. If ``camera`` is given and a good share of the points near
    that top lie within ``_TOP_BAND`` of the camera's minimum range, the top is not seen.
    """
    n = points_C.shape[0]
    if n == 0:
        return LoadExtent(0.0, True, 0)
    z_P = se3.transform_points(se3.invert(T_C_P), points_C)[:, 2]
    top = max(float(np.quantile(z_P, _TOP_QUANTILE)), 0.0)
    near_top = z_P >= top - _TOP_BAND
    if top >= column_height - _TOP_BAND:
        return LoadExtent(top, False, n, f"the load reaches the top of the searched column ({column_height:.2f} m above the deck)")
    if camera is not None and near_top.any():
        at_min_range = points_C[near_top, 2] <= camera.min_depth + _TOP_BAND
        if at_min_range.mean() >= _CUT_SHARE:
            return LoadExtent(
                top,
                False,
                n,
                f"the load's top is closer to the camera than its minimum range ({camera.min_depth:.2f} m): "
                f"seen up to {top:.2f} m above the deck",
            )
    return LoadExtent(top, True, n)


def tracking_box(bounds_P: tuple[np.ndarray, np.ndarray], top: float, margin: float) -> OrientedBox:
    """The update crop in the pallet frame: the reference's footprint (``bounds_P``) grown by
    ``margin``, from the reference's lowest point up to ``max(reference top, top)`` plus
    ``margin``. It does not grow downwards: the pallet only ever sits higher than the fork
    carries it, and what lies below the reference (the floor) must stay out."""
    lo, hi = bounds_P
    lo = np.array([lo[0] - margin, lo[1] - margin, lo[2]])
    hi = np.array([hi[0] + margin, hi[1] + margin, max(hi[2], top) + margin])
    return OrientedBox(se3.translation(*((lo + hi) / 2.0)), (hi - lo) / 2.0, "pallet")


def seen_at_start(points_C: np.ndarray, T_C0_C: np.ndarray, min_depth: float) -> np.ndarray:
    """Mask of the (N, 3) measured points whose material (moved into the start camera frame
    by ``T_C0_C``, through the guessed pallet pose) lay at least ``min_depth`` deep then."""
    z_C0 = points_C @ T_C0_C[2, :3] + T_C0_C[2, 3]
    return z_C0 >= min_depth
