"""Where the pallet really sits on the fork, measured at ``start``.

The configured placement (``pallet.heel_gap_m`` from the heel, centred, square to the
tines) is what the driver aimed for; a pallet not pushed fully onto the tines, off-centre
or turned sits elsewhere. The height offset is taken at the pallet's top-surface centre
(the gazing point): with the gazing point ``dx`` off, a pallet tipping by an angle ``a``
relative to the fork shows ``dx sin a`` more or less rise (5-10 mm for 8 cm at a few
degrees, more than the witness's release threshold).

:func:`measure_placement` finds the top deck's **near edge** (the end facing the truck,
always in view of the mast camera and never under the load): the fork-frame points of a
thin band at the deck's height are binned across the tines, each bin's near end (one of
its smallest x) is one sample of the edge, and a line fitted through the samples (robustly)
gives the yaw and the near face's distance from the heel; the deck's extent across the
tines, measured near that edge, gives the lateral offset. The pallet is taken to lie flat
on the tines (its height and pitch/roll on the fork are the configured ones).

When the edge is not seen well enough (too few samples, a width that disagrees with the
configured one, an implausible result), the configured placement is kept and ``reason``
says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..kinematics import CameraIntrinsics, OrientedBox, TruckKinematics, se3
from .sampling import crop

__all__ = ["Placement", "PlacementParams", "measure_placement", "nominal_placement"]


@dataclass(frozen=True)
class PlacementParams:
    """How :func:`measure_placement` looks for the deck's near edge (m, rad).

    ``max_shift``: how far beyond the configured footprint it looks (and the largest offset
    believed); ``band_below``/``band_above``: the band of heights around the deck's top
    surface taken as the deck (the upper part of its near face, its top, not the tines nor
    the load); ``bin_width``: width of the bins across the tines; ``min_bin_points``,
    ``min_bins``: points for a bin to count, bins for a fit; ``edge_rank``: the bin's near end is its
    ``edge_rank``-th smallest x (0: the smallest; a few stray points do not move it); ``max_residual``: edge samples farther than this from the
    fitted line are dropped (load, clutter) before the final fit; ``edge_depth``: the strip
    behind the edge whose extent across the tines gives the lateral offset;
    ``width_tolerance``: how much that extent may differ from the pallet's width;
    ``max_yaw``: the largest yaw believed.
    """

    max_shift: float = 0.15
    band_below: float = 0.011
    band_above: float = 0.006
    bin_width: float = 0.025
    min_bin_points: int = 4
    min_bins: int = 12
    edge_rank: int = 2
    max_residual: float = 0.008
    edge_depth: float = 0.08
    width_tolerance: float = 0.04
    max_yaw: float = math.radians(8.0)


@dataclass(frozen=True)
class Placement:
    """The pallet's placement on the fork at ``start``.

    ``T_fork_pallet``: its top-surface centre in the fork frame (the measured one, or the
    configured one when not ``measured``); ``dx`` (further out along the tines), ``dy`` (to
    the left), ``yaw`` (rad, about the fork's z): the offsets from the configured placement;
    ``num_bins``: edge samples the fit kept; ``edge_rms``: their RMS distance from the
    fitted edge (m); ``width``: the deck's measured extent across the tines (m);
    ``reason``: why the configured placement was kept (None when measured).
    """

    T_fork_pallet: np.ndarray = field(repr=False)
    dx: float
    dy: float
    yaw: float
    measured: bool
    num_bins: int = 0
    edge_rms: float = float("nan")
    width: float = float("nan")
    reason: str | None = None

    def describe(self) -> str:
        """One line for an event log."""
        if not self.measured:
            return f"configured placement kept: {self.reason}"
        return (f"pallet {1000 * self.dx:+.0f} mm along the tines, {1000 * self.dy:+.0f} mm left, "
                f"{math.degrees(self.yaw):+.1f} deg from the configured placement")


def nominal_placement(kin: TruckKinematics, reason: str | None = None, **diagnostics) -> Placement:
    """The configured placement (``reason``: why it is used)."""
    return Placement(kin.T_fork_pallet, 0.0, 0.0, 0.0, measured=False, reason=reason, **diagnostics)


def measure_placement(
    points_C: np.ndarray,
    T_C_fork: np.ndarray,
    kin: TruckKinematics,
    camera: CameraIntrinsics | None,
    keep=None,
    params: PlacementParams = PlacementParams(),
) -> Placement:
    """The pallet's placement on the fork from the start frame (organized or (N, 3) cloud in
    the camera frame; ``T_C_fork``: the fork's pose in it). ``keep``: optional mask function
    ``keep(points_C) -> bool mask`` applied to the band's points first (the tracker drops
    points on the tines with it). Never raises for bad data: falls back to
    :func:`nominal_placement` with a reason."""
    p, q = kin.pallet, params
    band = _band_box(kin, q)
    pts_C = crop(points_C, band.expressed_in(T_C_fork, "C"), camera)
    if keep is not None and pts_C.shape[0]:
        pts_C = pts_C[keep(pts_C)]
    xy = se3.transform_points(se3.invert(T_C_fork), pts_C)[:, :2]
    edges = _edge_samples(xy, q)
    if edges.shape[0] < q.min_bins:
        return nominal_placement(kin, f"the deck's near edge is not seen: {edges.shape[0]} samples, need {q.min_bins}", num_bins=edges.shape[0])
    fit = _fit_edge(edges, q)
    if fit is None:
        return nominal_placement(kin, "the deck's near edge is not straight (too few samples agree on a line)")
    a, b, kept, rms = fit  # near edge: x = a + b y
    yaw = -math.atan(b)
    u = np.array([math.cos(yaw), math.sin(yaw)])  # pallet x in the fork frame
    v = np.array([-math.sin(yaw), math.cos(yaw)])  # pallet y
    # the deck near its edge: its extent across the tines, measured along the pallet's y
    origin = np.array([a, 0.0])
    along, across = (xy - origin) @ u, (xy - origin) @ v
    strip = across[(along >= -q.max_residual) & (along <= q.edge_depth)]
    diag = dict(num_bins=kept, edge_rms=rms)
    if strip.shape[0] < q.min_bins * q.min_bin_points:
        return nominal_placement(kin, "too few points on the deck near its edge", **diag)
    lo, hi = np.quantile(strip, [0.003, 0.997])
    width = float(hi - lo)
    diag["width"] = width
    if abs(width - p.width) > q.width_tolerance:
        return nominal_placement(
            kin, f"the deck near its edge is {1000 * width:.0f} mm wide, the pallet {1000 * p.width:.0f} mm (cut off or cluttered)", **diag
        )
    centre_edge = origin + 0.5 * (lo + hi) * v
    centre = centre_edge + 0.5 * p.length * u
    nominal = kin.T_fork_pallet
    dx, dy = float(centre[0] - nominal[0, 3]), float(centre[1] - nominal[1, 3])
    near_face = float(centre_edge[0])
    if abs(yaw) > q.max_yaw or abs(dy) > q.max_shift or dx > q.max_shift or near_face < -q.max_residual:
        return nominal_placement(
            kin, f"implausible placement (dx {1000 * dx:.0f} mm, dy {1000 * dy:.0f} mm, yaw {math.degrees(yaw):.1f} deg)", **diag
        )
    T = se3.translation(centre[0], centre[1], nominal[2, 3]) @ se3.rot_z(yaw)
    return Placement(T, dx, dy, yaw, measured=True, **diag)


def _band_box(kin: TruckKinematics, q: PlacementParams) -> OrientedBox:
    """The deck band in the fork frame: from the heel to the configured far end plus
    ``max_shift``, the width plus ``max_shift`` on each side."""
    p = kin.pallet
    x0, x1 = 0.0, p.heel_gap + p.length + q.max_shift
    z0, z1 = p.deck_thickness - q.band_below, p.deck_thickness + q.band_above
    centre = se3.translation((x0 + x1) / 2.0, 0.0, (z0 + z1) / 2.0)
    return OrientedBox(centre, np.array([(x1 - x0) / 2.0, p.width / 2.0 + q.max_shift, (z1 - z0) / 2.0]), "fork")


def _edge_samples(xy: np.ndarray, q: PlacementParams) -> np.ndarray:
    """(K, 2) samples (y of the bin's centre, x of its near end) of the near edge."""
    if xy.shape[0] == 0:
        return np.empty((0, 2))
    k = np.floor(xy[:, 1] / q.bin_width).astype(np.int64)
    order = np.argsort(k, kind="stable")
    k, x = k[order], xy[order, 0]
    bins, starts, counts = np.unique(k, return_index=True, return_counts=True)
    out = [((b + 0.5) * q.bin_width, float(np.partition(x[s : s + c], q.edge_rank)[q.edge_rank]))
           for b, s, c in zip(bins, starts, counts) if c >= max(q.min_bin_points, q.edge_rank + 1)]
    return np.array(out).reshape(-1, 2)


def _fit_edge(edges: np.ndarray, q: PlacementParams):
    """Robust line ``x = a + b y`` through the edge samples: least squares, then again on
    the samples within ``max_residual`` (twice). None when too few samples agree."""
    y, x = edges[:, 0], edges[:, 1]
    # Start from the median line: clutter beside the pallet (the load's overhang, the
    # backrest's foot) lies nearer the truck than the edge, never on a line with it.
    a, b = float(np.median(x)), 0.0
    for i in range(3):
        r = x - (a + b * y)
        keep = np.abs(r) <= (max(q.max_residual, 3.0 * _mad(r)) if i == 0 else q.max_residual)
        if keep.sum() < q.min_bins:
            return None
        b, a = np.polyfit(y[keep], x[keep], 1)
    keep = np.abs(x - (a + b * y)) <= q.max_residual
    if keep.sum() < q.min_bins:
        return None
    rms = float(np.sqrt(np.mean((x[keep] - (a + b * y[keep])) ** 2)))
    return float(a), float(b), int(keep.sum()), rms


def _mad(r: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(r - np.median(r))))
