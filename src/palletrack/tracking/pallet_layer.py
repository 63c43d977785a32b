"""The pallet's own surfaces, fitted apart from its load: does the load still ride the pallet?

The joint registration fits the pallet and its load as one rigid body. Its points are
mostly the load's (a 1.5 m box leaves a few per cent of the pallet in view), so when the
load leans on the pallet the joint fit follows the load: valid, well fitting and wrong by
as much as the load leaned (a 1 deg lean gave valid estimates 1.0 deg off, every other
check passing).

The pallet layer is a second, small reference: the pallet's surfaces from
``crop_below_top`` under its deck's top to ``top`` above it (deck top, the top of its
faces), sampled apart from the joint reference so that a tall load does not crowd them
out, and off the load's footprint (the cells of a ``cell`` grid under the load, grown by
``load_clearance``), so that a load that moved brings none of its own surfaces into it. At
``update`` it is registered from the joint solution (:class:`LayerFit`). Whether that fit
can judge the joint one is its own pitch precision (information scaled by its residual
variance): a depth camera on the chassis that sees the deck in front of the load gives
0.005-0.02 deg, the mast camera alone on a carton 0.02-0.03 deg, under a 1.5 m box
0.05-0.13 deg. A fit judges only when its own precision meets ``max_pitch_std``, and the
layer is built only when its precision predicted at ``start`` meets half of it: the
updates' fits came out 1-1.5 times that prediction (0.018 -> 0.027-0.038 deg in
``bench/tracker.py``'s descent), so a layer predicted above half the limit is rarely
usable, and would cost a registration per frame for nothing.

That precision is optimistic: the strips a load leaves visible carry systematic errors the
point-to-plane model does not know. In the simulator, rigid loads put the joint fit up to
0.17 deg off the layer fit at a std of 0.006-0.008 deg (a camera high on the chassis that
sees the deck's side strip), and up to 0.24 deg at 0.014-0.02 deg (one low on the chassis
that sees its front): about 25 of its own sigmas. So the check fails above
``max(min_disagreement, sigmas * std)`` (0.2 deg, 25 sigma), a single failed frame is only
invalid, and ``latch_after`` failures in a row make the load count as moved. The layer fit
is never reported as the estimate (docs/tracker.md, "The load check").

:func:`load_check` is the :class:`~palletrack.tracking.integrity.Check` ``"load"``: the
joint fit's pitch relative to the layer fit's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kinematics import OrientedBox, se3
from .crop import LoadExtent
from .integrity import Check
from .observability import DOF_NAMES
from .reference import Reference, build_reference
from .registration import Registration, RegistrationParams

__all__ = ["PalletLayerParams", "LoadFootprint", "PalletLayer", "LayerFit", "LoadCheckUnavailable", "tall_load", "build_layer", "load_check"]

#: The update crop: the layer reference's footprint grown by this on every side (m).
_BOX_MARGIN = 0.05


@dataclass(frozen=True)
class PalletLayerParams:
    """Settings of the pallet-layer fit (metres, radians); ``enabled=False`` skips it. The
    layer reaches the tracker's ``crop_below_top`` under the deck's top. ``latch_after``:
    this many failed load checks in a row and the load counts as moved: from then on an
    estimate the layer cannot check is invalid. ``required``: a start whose layer cannot be
    built raises :class:`LoadCheckUnavailable` (tracking does not start)."""

    enabled: bool = True
    num_points: int = 3000
    top: float = 0.02
    load_clearance: float = 0.03
    cell: float = 0.01
    max_pitch_std: float = math.radians(0.02)
    min_disagreement: float = math.radians(0.2)
    sigmas: float = 25.0
    latch_after: int = 2
    takeover: float = math.radians(0.05)
    min_points: int = 300
    required: bool = False

    def __post_init__(self) -> None:
        if not (self.num_points >= self.min_points >= 10):
            raise ValueError("PalletLayerParams: num_points >= min_points >= 10")
        if not (self.cell > 0 and self.load_clearance >= 0 and self.top > 0):
            raise ValueError("PalletLayerParams: cell > 0, load_clearance >= 0, top > 0")
        if not (self.max_pitch_std > 0 and self.min_disagreement > 0 and self.sigmas > 0 and self.takeover > 0 and self.latch_after >= 1):
            raise ValueError("PalletLayerParams: max_pitch_std, min_disagreement, sigmas, takeover > 0, latch_after >= 1")


class LoadCheckUnavailable(ValueError):
    """The load check is required and the start view cannot build it (tracking does not
    start). ``required_by``: why it is required -- ``tracker.load_check_required``, or the
    load measured tall at start (:func:`tall_load`)."""

    def __init__(self, reason: str, required_by: str = "tracker.load_check_required"):
        self.reason, self.required_by = reason, required_by
        super().__init__(f"cannot start tracking: the load check is required ({required_by}) and cannot be built: {reason}")


def tall_load(extent: LoadExtent | None, limit: float | None) -> str | None:
    """Why the load measured at ``start`` makes the load check required, or None: it
    reaches higher than ``limit`` above the deck (``tracker.load_check_required_above_m``;
    None: never), or its top is not seen, so it may. A tall load can lean on its pallet, and
    the fit of pallet and load then follows the load: valid, well fitting and as wrong as
    the lean (the mast camera alone: 0.94 deg off under a 1 deg lean, docs/tracker.md)."""
    if limit is None or extent is None:
        return None
    what = f"over tracker.load_check_required_above_m = {limit:.2f} m: a tall load can lean on its pallet unseen"
    if extent.top > limit:
        return f"the load reaches {extent.top:.2f} m above the deck, {what}"
    if not extent.top_seen:
        return f"the load's top is not seen ({extent.reason}), so it may reach {what}"
    return None


@dataclass(frozen=True, eq=False)
class LoadFootprint:
    """Where the load stands on the pallet: occupied cells of a grid in the pallet frame's
    x-y plane (``origin``: the grid's lower corner, ``cell``: its size), grown by the
    clearance."""

    origin: np.ndarray
    cell: float
    occupied: np.ndarray

    @classmethod
    def of(cls, points_P: np.ndarray, above: float, cell: float, clearance: float) -> "LoadFootprint":
        """The footprint of the reference points higher than ``above`` over the deck."""
        load = points_P[points_P[:, 2] > above, :2]
        if load.shape[0] == 0:
            return cls(np.zeros(2), cell, np.zeros((0, 0), dtype=bool))
        grow = int(math.ceil(clearance / cell))
        origin = load.min(axis=0) - (grow + 1) * cell
        ij = np.floor((load - origin) / cell).astype(np.intp)
        shape = tuple(ij.max(axis=0) + grow + 2)
        occ = np.zeros(shape, dtype=bool)
        occ[ij[:, 0], ij[:, 1]] = True
        if grow:  # dilate by a square of +-grow cells
            grown = np.zeros_like(occ)
            for di in range(-grow, grow + 1):
                for dj in range(-grow, grow + 1):
                    grown |= np.roll(np.roll(occ, di, axis=0), dj, axis=1)
            occ = grown
        return cls(origin, cell, occ)

    def clear(self, points_P: np.ndarray) -> np.ndarray:
        """Mask of the (N, 3) points in the pallet frame outside the footprint."""
        if self.occupied.size == 0:
            return np.ones(points_P.shape[0], dtype=bool)
        ij = np.floor((points_P[:, :2] - self.origin) / self.cell).astype(np.intp)
        inside = (ij >= 0).all(axis=1) & (ij[:, 0] < self.occupied.shape[0]) & (ij[:, 1] < self.occupied.shape[1])
        hit = np.zeros(points_P.shape[0], dtype=bool)
        hit[inside] = self.occupied[ij[inside, 0], ij[inside, 1]]
        return ~hit


@dataclass(frozen=True, eq=False)
class PalletLayer:
    """The pallet layer kept at ``start``: its ``reference`` (None when not built, ``reason``
    says why), the load's ``footprint``, the ``box_P`` cropped at updates and the pitch std
    it predicts at the start frame's noise (rad)."""

    reference: Reference | None
    footprint: LoadFootprint
    box_P: OrientedBox | None
    predicted_pitch_std: float
    reason: str | None = None

    def describe(self) -> str:
        """One line for an event log: whether the load check runs this descent, and why not."""
        if self.reference is None:
            return f"load check off: {self.reason}"
        return f"load check on: the pallet's own surfaces pin its pitch to {math.degrees(self.predicted_pitch_std):.3f} deg"

    def keep(self, points_C: np.ndarray, T_C_P: np.ndarray) -> np.ndarray:
        """The (N, 3) points in C (the pallet at ``T_C_P``) outside the load's footprint."""
        if points_C.shape[0] == 0:
            return points_C
        return points_C[self.footprint.clear(se3.transform_points(se3.invert(T_C_P), points_C))]


def build_layer(
    points_C0: np.ndarray,
    T_C0_P: np.ndarray,
    T_C0_fork: np.ndarray,
    footprint: LoadFootprint,
    noise_sigma: float,
    registration: RegistrationParams,
    params: PalletLayerParams,
    below_top: float,
) -> PalletLayer:
    """The layer from the start frame's points of the pallet's top layer (in C0, off the
    tines and off the load's ``footprint``); ``noise_sigma`` (m): the start frame's own fit
    RMSE, for the predicted pitch std."""
    pts = points_C0
    if pts.shape[0] < params.min_points:
        return PalletLayer(None, footprint, None, float("nan"), f"only {pts.shape[0]} points of the pallet's own surfaces in view (need {params.min_points})")
    ref = build_reference(pts, T_C0_P, T_C0_fork, registration)
    std = _pitch_std(ref.information, registration.free_indices, noise_sigma)
    lo, hi = ref.bounds()
    m = _BOX_MARGIN
    lo = np.array([lo[0] - m, lo[1] - m, -below_top])
    hi = np.array([hi[0] + m, hi[1] + m, params.top])
    box = OrientedBox(se3.translation(*((lo + hi) / 2.0)), (hi - lo) / 2.0, "pallet")
    if not std <= params.max_pitch_std / 2:  # the updates' fits come out 1-1.5 times the start's prediction
        return PalletLayer(None, footprint, box, std, f"the pallet's own surfaces in view pin its pitch to {math.degrees(std):.3f} deg "
                           f"(need {math.degrees(params.max_pitch_std / 2):.3f} deg at start)")
    return PalletLayer(ref, footprint, box, std)


@dataclass(frozen=True)
class LayerFit:
    """The pallet layer registered from the joint solution: its pose ``T_C_P``, pitch std
    (rad, from its information and residual variance), points, and the joint fit's pitch
    relative to it (``raw_shift``, rad) less the ``offset`` the two had while they agreed
    (``load_shift``: how far the joint fit, pulled by the load, is pitched off the pallet's
    own surfaces)."""

    registration: Registration
    pitch_std: float
    load_shift: float
    usable: bool
    note: str
    raw_shift: float = float("nan")
    offset: float = 0.0

    @property
    def T_C_P(self) -> np.ndarray:
        """The layer's pose with its offset put back: where the joint fit would put a pallet
        whose load has not moved."""
        return self.registration.T_C_P @ se3.rot_y(self.offset)

    @classmethod
    def of(cls, reg: Registration, T_C_P_joint: np.ndarray, free, params: PalletLayerParams, min_fitness: float,
           offset: float = 0.0) -> "LayerFit":
        std = _pitch_std(reg.information, free, reg.inlier_rmse) if reg.reason is None else float("nan")
        raw = se3.pitch(se3.invert(reg.T_C_P) @ T_C_P_joint) if reg.reason is None else float("nan")
        why = []
        if reg.reason is not None:
            why.append(f"its registration failed: {reg.reason}")
        elif not reg.converged:
            why.append("its registration did not converge")
        elif reg.fitness < min_fitness:
            why.append(f"fitness {reg.fitness:.2f} below {min_fitness:.2f}")
        elif reg.num_measured < params.min_points:
            why.append(f"only {reg.num_measured} points")
        elif not std <= params.max_pitch_std:
            why.append(f"pitch std {math.degrees(std):.3f} deg > {math.degrees(params.max_pitch_std):.3f} deg")
        note = "the pallet's own surfaces: " + ("; ".join(why) if why else f"pitch std {math.degrees(std):.3f} deg")
        return cls(reg, std, raw - offset, not why, note, raw, offset)


def load_check(fit: LayerFit | None, params: PalletLayerParams, reason: str | None = None) -> Check:
    """The ``"load"`` check of the joint fit against the pallet layer's (cannot judge
    without a usable layer fit; ``reason``: why there is none)."""
    if fit is None or not fit.usable:
        return Check("load", float("nan"), params.min_disagreement, applicable=False, note=reason or (fit.note if fit else "no layer fit"))
    threshold = max(params.min_disagreement, params.sigmas * fit.pitch_std)
    return Check(
        "load",
        abs(fit.load_shift),
        threshold,
        note=f"the fit of pallet and load is pitched {math.degrees(fit.load_shift):+.2f} deg off the pallet's own surfaces "
        f"(their fit's pitch std {math.degrees(fit.pitch_std):.3f} deg; limit {math.degrees(threshold):.2f} deg): "
        "the load has moved on the pallet",
    )


def _pitch_std(information: np.ndarray, free, sigma: float) -> float:
    free = list(free)
    k = DOF_NAMES.index("pitch")
    if k not in free or not math.isfinite(sigma):
        return float("nan")
    try:
        cov = np.linalg.inv(information[np.ix_(free, free)]) * sigma * sigma
    except np.linalg.LinAlgError:
        return float("nan")
    return math.sqrt(max(cov[free.index(k), free.index(k)], 0.0))
