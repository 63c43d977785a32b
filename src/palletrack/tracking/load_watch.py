"""What the load check remembers over a descent: where the pallet layer sat, its own offset
and scatter against the joint fit, and whether the load has moved on the pallet.

:class:`LoadWatch` is the :class:`~palletrack.tracking.multi.MultiSensorTracker`'s state for
the ``"load"`` check (:mod:`.pallet_layer`): it chooses where each frame's layer fit starts,
learns the layer's offset and scatter from the first frames where the two fits agree, says
whether the layer takes over as the estimate (or the two disagree and neither can be
used), and latches "the load moved" after
``latch_after`` failed checks in a row.
"""

from __future__ import annotations

import math

import numpy as np

from ..kinematics import se3
from .integrity import Check
from .pallet_layer import LayerFit, PalletLayerParams

__all__ = ["LoadWatch", "LAYER_ESTIMATE_STD_SHARE", "AGREE", "TAKE_OVER", "SUSPECT"]

#: What :meth:`LoadWatch.verdict` makes of the joint fit against a usable layer fit.
AGREE, TAKE_OVER, SUSPECT = "agree", "take over", "suspect"

#: The pallet layer's fit is the estimate (the load moved) only with a pitch std up to this
#: share of the one it may judge the load with: its errors ran to 6 of its sigmas (0.12 deg at
#: 0.019 deg, where a leaning 1.2 m box hid most of the deck's strip from the guard camera;
#: 0.06 deg at 0.014 deg; tests/test_track_load_check.py).
LAYER_ESTIMATE_STD_SHARE = 0.75
#: The layer's own pitch offset against the joint fit is the median of its first this many
#: fits (the load check then judges the joint fit against the layer less it, and only then
#: may the layer take over): the truck state's noise at the start frame, frozen into both
#: references, put it at -0.05 deg for a whole descent in the simulator (tall-carton-1.5,
#: tall-carton-lean) where a frame's scatter is +-0.03 deg. At most ``_MAX_OFFSET``: a load
#: that leans in those first frames (0.6 s at 5 Hz) hides at most that much of its lean.
_OFFSET_FRAMES = 3
_MAX_OFFSET = math.radians(0.1)
#: A shift within this many of the layer fit's own sigmas is its noise, not a lean: the chassis
#: camera low at the pallet's front pins the layer to 0.015 deg, and a rigid load showed +0.05 deg.
_TAKEOVER_SIGMAS = 5.0
#: Nor is one within this many of the layer's scatter against the joint fit, measured over the
#: first ``_SPREAD_FRAMES`` frames where they agreed: it grows with the truck state's noise
#: (it moves one sensor's points against the other's), which the fit's own sigma does not see.
#: Below it the joint fit is the estimate, and it follows a lean fully: at 5 (0.15 deg at a
#: 0.03 deg scatter), plus the layer's own drift over the descent (0.05 deg), sweep-tall
#: run 76 had a valid estimate 0.263 deg off and run 133 0.251 deg; at 3, 0.16 and 0.12, the
#: rigid runs of the highest state noise unchanged (runs 10, 32, 84, 104, 127: worst valid
#: 0.12-0.20 deg either way; docs/tracker.md, "The load check"). (At 3-4, before the sensors'
#: points were shuffled, run 10 had come out 0.21 deg where its joint fit's own was 0.15.)
_TAKEOVER_SPREADS = 3.0
_SPREAD_FRAMES = 10


class LoadWatch:
    """The load check's memory over one descent (a new one at every ``start``)."""

    def __init__(self, params: PalletLayerParams):
        self.params = params
        self.moved: str | None = None  # once the load was seen to move: what was seen
        self._fails = 0  # failed load checks in a row
        self._T_joint_layer = np.eye(4)  # the last usable layer fit relative to its joint fit
        self._T_fork_layer: np.ndarray | None = None  # and relative to the fork (the pallet carried)
        self._agreed: list[float] = []  # the layer's raw pitch against the joint fit, while they agreed

    def guess(self, T_C_P_joint: np.ndarray, T_C_fork: np.ndarray, joint_valid: bool) -> np.ndarray:
        """Where this frame's layer fit starts (the pallet carried): where the last one sat
        relative to the joint fit; once the load has moved (or the joint fit is invalid),
        the last layer fit carried by the fork (the joint fit follows the load)."""
        if self._T_fork_layer is not None and (self.moved is not None or not joint_valid):
            return T_C_fork @ self._T_fork_layer
        return T_C_P_joint @ self._T_joint_layer

    def offset(self) -> float:
        """The layer's own pitch offset against the joint fit: the median over the first
        ``_OFFSET_FRAMES`` usable layer fits, at most ``_MAX_OFFSET`` (0 before)."""
        if len(self._agreed) < _OFFSET_FRAMES:
            return 0.0
        return float(np.clip(np.median(self._agreed[:_OFFSET_FRAMES]), -_MAX_OFFSET, _MAX_OFFSET))

    def spread(self) -> float:
        """The scatter of the layer's pitch against the joint fit over the first
        ``_SPREAD_FRAMES`` frames where they agreed (1.48 x median absolute deviation; 0 with
        fewer than 5)."""
        x = np.asarray(self._agreed)
        return float(1.4826 * np.median(np.abs(x - np.median(x)))) if x.size >= 5 else 0.0

    def count(self, check: Check) -> None:
        """One frame's load check: a failure in a row more, or none; ``latch_after`` in a row
        and the load counts as moved (for the rest of the descent)."""
        if not check.applicable:
            return
        self._fails = self._fails + 1 if check.failed else 0
        if self._fails >= self.params.latch_after and self.moved is None:
            self.moved = check.note

    def verdict(self, fit: LayerFit, T_C_P_joint: np.ndarray, T_C_fork: np.ndarray) -> str:
        """A usable layer ``fit`` seen: remember where it sat, and say what it makes of the
        joint fit: :data:`TAKE_OVER` (the load moved, or the two fits disagree beyond the
        layer's own noise and the layer is precise enough to be the estimate),
        :data:`SUSPECT` (they disagree beyond that noise, but the layer is too loose to be
        the estimate: neither can be used), else :data:`AGREE` (the frame counts towards the
        layer's offset and scatter).

        Before the offset is known, a shift up to that offset's bound may be the layer's own;
        within its own noise (its fit's sigma, and its scatter against the joint fit while they
        agreed) the joint fit is the estimate (the check judges it)."""
        p = self.params
        self._T_joint_layer = se3.invert(T_C_P_joint) @ fit.registration.T_C_P
        self._T_fork_layer = se3.invert(T_C_fork) @ fit.registration.T_C_P
        calibrated = len(self._agreed) >= _OFFSET_FRAMES
        limit = max(p.takeover if calibrated else _MAX_OFFSET, _TAKEOVER_SIGMAS * fit.pitch_std, _TAKEOVER_SPREADS * self.spread())
        apart = abs(fit.load_shift) > limit
        if self.moved is not None or (apart and fit.pitch_std <= LAYER_ESTIMATE_STD_SHARE * p.max_pitch_std):
            return TAKE_OVER
        if apart:
            return SUSPECT
        if len(self._agreed) < _SPREAD_FRAMES:
            self._agreed.append(fit.raw_shift)
        return AGREE
