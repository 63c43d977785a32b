"""Integrity: does a converged, well-fitting registration deserve to be believed?

ICP can converge with a good fitness onto a wrong pose: a local minimum after a large jump
of the pallet between frames, a crop that cuts the load, a load that has moved on the
pallet (the estimate then follows the load, not the pallet). The gates in the tracker
(fitness, convergence, correction size) do not see those. Each check here looks at the
fine stage's last linearization (:class:`~palletrack.tracking.registration.FitResiduals`)
and returns a :class:`Check`: a statistic and the threshold above which it fails.

- ``residuals``: the inlier RMSE of the fit over the RMSE of the start frame's own
  points against the reference at the start pose (:func:`baseline_fit`, measured once at
  ``start``: the same sensor, surfaces and noise, no motion). A fit stuck on a wrong
  pose leaves residuals several times that baseline. The limit grows with the pallet's
  range from the camera over its range at start (depth noise grows with range: at the end
  of a 1.17 m withdrawal the right pose's RMSE was 2.8 times the start's, sweep run 94).
- ``parts``: the pallet itself (reference points up to ``split_height`` above the deck:
  deck top, near face) and the load (above it) must agree on the pallet's pitch. One
  weighted Gauss-Newton step from the joint solution is taken on each part's rows alone
  (no new correspondences); the difference of their pitch steps is the disagreement, its
  standard deviation comes from each part's information and the fit's residual variance.
  It fails above ``max(max_part_disagreement, part_sigmas * sigma)``; it cannot judge
  (``applicable=False``) when a part has fewer than ``part_min_points`` rows or the
  disagreement's sigma exceeds ``part_max_sigma`` (the deck of a tall load is barely seen).

:class:`Integrity` sums them up: ``score`` is the largest ``value / threshold`` of the
checks that could judge (<= 1: ok), ``reason`` names the failing check.

Several sensors: every check works on rows of residuals; a tracker with several sensors
would keep one baseline per sensor and label rows by sensor, and ``parts`` generalizes to
any labelling of the rows into two disjoint sets (pallet vs load, one sensor vs the others).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kinematics import se3
from .observability import DOF_NAMES
from .reference import Reference
from .registration import FitResiduals, RegistrationParams, nearest_correspondences

__all__ = ["IntegrityParams", "Baseline", "Check", "Integrity", "baseline_fit", "check_integrity"]


@dataclass(frozen=True)
class IntegrityParams:
    """Thresholds of the integrity checks (radians, metres); ``enabled=False`` skips them
    (every estimate then carries ``Integrity.skipped()``)."""

    enabled: bool = True
    max_rmse_ratio: float = 2.5
    split_height: float = 0.02
    max_part_disagreement: float = math.radians(0.5)
    part_sigmas: float = 10.0
    part_max_sigma: float = math.radians(0.08)
    part_min_points: int = 200

    def __post_init__(self) -> None:
        if not (self.max_rmse_ratio > 1 and self.max_part_disagreement > 0 and self.part_sigmas > 0 and self.part_max_sigma > 0):
            raise ValueError("IntegrityParams: max_rmse_ratio > 1, max_part_disagreement, part_sigmas, part_max_sigma > 0")
        if self.part_min_points < 10:
            raise ValueError("IntegrityParams: part_min_points >= 10")


@dataclass(frozen=True)
class Baseline:
    """How well the start frame's own points fit the reference at the start pose:
    ``rmse`` (m) and ``fitness`` of a second sample of the start frame (:func:`baseline_fit`)."""

    rmse: float
    fitness: float
    num_points: int


@dataclass(frozen=True)
class Check:
    """One check: its statistic ``value``, the ``threshold`` it fails above, and whether it
    could judge this frame at all (``applicable``); ``note`` says what it saw."""

    name: str
    value: float
    threshold: float
    applicable: bool = True
    note: str = ""

    @property
    def ratio(self) -> float:
        """``value / threshold`` (NaN when the check could not judge)."""
        return self.value / self.threshold if self.applicable else float("nan")

    @property
    def failed(self) -> bool:
        return bool(self.applicable and self.value > self.threshold)


@dataclass(frozen=True)
class Integrity:
    """The integrity verdict of one frame's estimate.

    - ``ok``: every check that could judge passed;
    - ``score``: the largest ``value / threshold`` over those checks (dimensionless; the
      estimate fails above 1); NaN when no check ran;
    - ``reason``: why it failed (None when ok), or why nothing was checked;
    - ``checks``: each check's numbers, for diagnostics.

    The tracker never reports a failed estimate as valid: ``integrity.ok`` False makes
    ``TrackingEstimate.valid`` False with ``reason`` ``"integrity check failed: ..."``.
    """

    ok: bool
    score: float
    reason: str | None = None
    checks: tuple[Check, ...] = ()

    @classmethod
    def not_checked(cls, reason: str = "no registration to check") -> "Integrity":
        return cls(ok=False, score=float("nan"), reason=reason)

    @classmethod
    def skipped(cls) -> "Integrity":
        """The checks are switched off (``IntegrityParams.enabled=False``)."""
        return cls(ok=True, score=float("nan"), reason="integrity checks disabled")

    @classmethod
    def of(cls, checks: tuple[Check, ...]) -> "Integrity":
        judged = [c for c in checks if c.applicable]
        if not judged:
            return cls(ok=True, score=float("nan"), reason="no check could judge this frame", checks=checks)
        worst = max(judged, key=lambda c: c.ratio)
        failed = [c for c in judged if c.failed]
        reason = "; ".join(f"{c.name}: {c.note}" for c in failed) or None
        return cls(ok=not failed, score=worst.ratio, reason=reason, checks=checks)


def baseline_fit(reference: Reference, points_C0: np.ndarray, max_distance: float, num_threads: int = 1) -> Baseline:
    """:class:`Baseline` from (N, 3) points of the start frame (another sample than the
    reference's) in the start camera frame, at the start pose. Points that are the very
    pixels kept in the reference (distance 0) are left out."""
    T_P_C0 = se3.invert(reference.T_C0_P)
    u = points_C0 @ T_P_C0[:3, :3].T + T_P_C0[:3, 3]
    ok, j, r = nearest_correspondences(reference, u, max_distance, num_threads)
    distinct = np.linalg.norm(u[ok] - reference.points_P[j], axis=1) > 1e-9
    r = r[distinct]
    rmse = float(np.sqrt(np.mean(r * r))) if r.size else float("nan")
    return Baseline(rmse=rmse, fitness=float(ok.mean()) if ok.size else float("nan"), num_points=int(r.size))


def _residual_check(inlier_rmse: float, baseline: Baseline, params: IntegrityParams, range_ratio: float = 1.0) -> Check:
    if not (math.isfinite(baseline.rmse) and baseline.rmse > 0 and math.isfinite(inlier_rmse)):
        return Check("residuals", float("nan"), params.max_rmse_ratio, applicable=False, note="no baseline")
    ratio = inlier_rmse / baseline.rmse
    # depth noise grows with range: a pallet seen from further away than at start (the truck
    # backing out) leaves larger residuals on the right pose; never tighter than at start
    scale = max(1.0, range_ratio) if math.isfinite(range_ratio) else 1.0
    limit = params.max_rmse_ratio * scale
    further = f", x{scale:.2f} for the range" if scale > 1.0 else ""
    return Check(
        "residuals",
        ratio,
        limit,
        note=f"inlier RMSE {1000 * inlier_rmse:.1f} mm is {ratio:.1f} times the start frame's {1000 * baseline.rmse:.1f} mm "
        f"(limit {limit:.1f}{further}): the fit is off the surfaces",
    )


def _part_check(res: FitResiduals, reference: Reference, free: np.ndarray, params: IntegrityParams) -> Check:
    name = "parts"
    free = list(free)
    pitch = DOF_NAMES.index("pitch")
    if pitch not in free:
        return Check(name, float("nan"), params.max_part_disagreement, applicable=False, note="pitch is locked")
    ip = free.index(pitch)
    z_ref = reference.points_P[res.ref_index, 2]
    J = res.jacobian[:, free]
    w, r = res.weights, res.residuals
    dof = max(float(np.sum(w)) - len(free), 1.0)
    s2 = float(np.sum(w * r * r)) / dof
    steps, variances = [], []
    for label, mask in (("the pallet", z_ref <= params.split_height), ("the load", z_ref > params.split_height)):
        n = int(mask.sum())
        if n < params.part_min_points:
            return Check(name, float("nan"), params.max_part_disagreement, applicable=False, note=f"{label}: only {n} points")
        Jw = J[mask] * w[mask, None]
        H = Jw.T @ J[mask]
        try:
            H_inv = np.linalg.inv(H)
        except np.linalg.LinAlgError:
            return Check(name, float("nan"), params.max_part_disagreement, applicable=False, note=f"{label}: degenerate")
        steps.append(-(H_inv @ (Jw.T @ r[mask]))[ip])
        variances.append(s2 * H_inv[ip, ip])
    sigma = math.sqrt(max(variances[0] + variances[1], 0.0))
    disagreement = abs(steps[0] - steps[1])
    if not sigma <= params.part_max_sigma:
        return Check(
            name,
            disagreement,
            params.max_part_disagreement,
            applicable=False,
            note=f"cannot resolve: pitch sigma {math.degrees(sigma):.2f} deg (the pallet's own surfaces are barely seen)",
        )
    threshold = max(params.max_part_disagreement, params.part_sigmas * sigma)
    return Check(
        name,
        disagreement,
        threshold,
        note=f"the pallet and its load disagree on the pitch by {math.degrees(disagreement):.2f} deg "
        f"(limit {math.degrees(threshold):.2f} deg): the load has moved on the pallet, or the fit is biased",
    )


def check_integrity(
    res: FitResiduals | None,
    inlier_rmse: float,
    reference: Reference,
    baseline: Baseline | None,
    registration: RegistrationParams,
    params: IntegrityParams,
    range_ratio: float = 1.0,
) -> Integrity:
    """Run the checks on a registration's final linearization. ``range_ratio``: the
    pallet's distance from the camera now over its distance at start (the residual check's
    limit scales with it when above 1: depth noise grows with range)."""
    if not params.enabled:
        return Integrity.skipped()
    if res is None:
        return Integrity.not_checked("the registration gave no residuals")
    checks = []
    if baseline is not None:
        checks.append(_residual_check(inlier_rmse, baseline, params, range_ratio))
    checks.append(_part_check(res, reference, registration.free_indices, params))
    return Integrity.of(tuple(checks))
