"""What the tracker returns for one frame."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .integrity import Integrity

__all__ = ["TrackingEstimate"]


@dataclass(frozen=True, kw_only=True)
class TrackingEstimate:
    """One frame's pallet estimate (SI units, radians).

    ``valid`` is False when the frame cannot give a trustworthy estimate; ``reason`` then
    says why and the four estimates below are NaN. The registration figures
    (``T_C_correction``, ``fitness``, ...) are then diagnostics of the rejected fit (NaN or
    zero where no registration ran), never a result.

    - ``relative_tilt``: pallet pitch relative to the fork (what the controller drives to 0),
      with the tilt sign convention (positive: the pallet's far end is lower than the fork's
      line would put it).
    - ``pallet_tilt_change``: pallet pitch change in frame o since ``start``.
    - ``height_offset``: how far the pallet sits above where the fork would carry it (m);
      about 0 while carried, grows once the pallet rests and the fork keeps going down.
    - ``relative_roll``: pallet roll relative to the fork.
    - ``T_C_correction``: 4x4 rigid motion in the (current) camera frame that takes the
      predicted pallet onto the measured one: the fork-carried pose, or the prior given to
      ``update`` (``prior_T_o_pallet``); close to identity while the prediction holds.
    - ``fitness``: share of the measured points that lie near the registered reference;
      ``inlier_rmse``: their RMS point-to-plane distance (m).
    - ``iterations``/``converged``: of the registration; ``num_reference``/``num_measured``:
      points registered; ``elapsed_s``: wall time of the ``update`` call.
    - ``information``: 6x6 Gauss-Newton information of the registration at the solution, for
      perturbations in the pallet's own frame, twist order (roll, pitch, yaw, x, y, z); its
      eigenvalues say how well each direction was observed (see the README, "Tracker").
      NaN when no registration ran.
    - ``T_o_pallet``: the estimated pallet pose (top-surface centre) in o at the frame's
      fork state; always filled when valid, NaN when invalid.
    - ``integrity``: :class:`~palletrack.tracking.integrity.Integrity` of the fit (a score,
      <= 1 passes, and a reason). ``valid`` implies ``integrity.ok``: a fit that converged
      and fits well but fails an integrity check is returned with ``valid=False`` and the
      reason ``"integrity check failed: ..."``, its integrity kept for diagnostics.
    - ``sensors``: the sensors whose frames went into the estimate (empty: the single-camera
      tracker); ``missing``: which configured sensors sent no frame (None: none missing;
      :class:`~palletrack.tracking.multi.MultiSensorTracker`).
    - ``load_shift``: the pitch of the pallet-and-load fit relative to the pallet's own
      surfaces (rad; positive as ``relative_tilt``), where a fit of those could measure it
      (NaN elsewhere; :mod:`~palletrack.tracking.pallet_layer`): how far the load has
      leaned on its pallet since ``start``.
    - ``surfaces``: what the estimate is a fit of: ``"pallet and load"`` (the reference as
      one rigid body, the usual case) or ``"pallet"`` (the pallet's own surfaces alone: the
      load moved on the pallet, and the joint fit follows the load; ``load_shift`` says by
      how much).
    - ``unjudged``: invalid only because the load check, which must judge this estimate
      (``tracker.load_check_required``, or the load was seen to move on its pallet), could
      not (a sensor dropped out, the pallet's own surfaces too few or too loose in this
      frame); the fit itself passed its gates. The controller stops the fork and waits for
      an estimate it can judge (``controller.unjudged_timeout_s``) instead of counting it
      towards ``max_invalid_frames``.
    """

    valid: bool
    reason: str | None = None
    relative_tilt: float = float("nan")
    pallet_tilt_change: float = float("nan")
    height_offset: float = float("nan")
    relative_roll: float = float("nan")
    T_C_correction: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))
    fitness: float = float("nan")
    inlier_rmse: float = float("nan")
    iterations: int = 0
    converged: bool = False
    num_reference: int = 0
    num_measured: int = 0
    elapsed_s: float = 0.0
    information: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))
    T_o_pallet: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))
    integrity: Integrity = field(default_factory=Integrity.not_checked)
    sensors: tuple[str, ...] = ()
    missing: str | None = None
    load_shift: float = float("nan")
    surfaces: str = "pallet and load"
    unjudged: bool = False

    @classmethod
    def invalid(cls, reason: str, **kwargs) -> "TrackingEstimate":
        return cls(valid=False, reason=reason, **kwargs)
