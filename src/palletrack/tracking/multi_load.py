"""The load check of :class:`~palletrack.tracking.multi.MultiSensorTracker` (a mixin):
the pallet layer kept at ``start``, registered at every carried update from the joint fit,
judging it (the ``"load"`` check, :mod:`.pallet_layer`, memory in :mod:`.load_watch`),
taking over as the estimate where the load moved on the pallet, and the layer's fit for the
resting pallet's position once it did. An estimate the check must judge and cannot is
invalid with ``unjudged`` set (the controller waits).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ..kinematics import ForkState, se3
from .estimate import TrackingEstimate
from .integrity import Check, Integrity
from .load_watch import AGREE, LAYER_ESTIMATE_STD_SHARE, TAKE_OVER
from .pallet_layer import LayerFit, LoadFootprint, PalletLayer, build_layer, load_check
from .prediction import predict_pallet
from .registration import register
from .sampling import downsample
from .sensor_input import _Bundle, _imprecise, _Input, _numbers, _sample, _to_C, _with_check
from .tracker import gate_fit

__all__ = ["LoadCheckSteps"]


class LoadCheckSteps:
    """The load-check steps of :class:`~palletrack.tracking.multi.MultiSensorTracker` (uses
    its layer, watch, registration, gates, crops and kinematics)."""

    def _start_layer(self, inputs: list[_Input], ref, T_C0_fork: np.ndarray) -> PalletLayer:
        """The pallet layer from every start frame (all their points in the layer's box, off
        the tines and the load's footprint, ``num_points`` per sensor)."""
        p, c = self.pallet_layer_params, self.crop_settings
        footprint = LoadFootprint.of(ref.points_P, p.top, p.cell, p.load_clearance)
        box_fork = self.kinematics.pallet_box_fork(p.top, c.below_top, c.margin)
        T_P_C0 = se3.invert(ref.T_C0_P)
        parts = []
        for i in inputs:
            # every point in the box, smoothed as the updates' crops are (``_crops``): a
            # layer of raw points against denoised ones put a rigid load's shift up to
            # 0.23 deg where 0.14 remain (bench/load_shift.py)
            pts, _ = _sample(i, box_fork.expressed_in(i.T_S_fork, "S", check=False), i.frame.points.size, self._rng, c.denoise, 1.0)
            pts = _to_C(self._off_tines(pts, i.T_S_fork), i.T_C_S)
            pts = pts[footprint.clear(se3.transform_points(T_P_C0, pts))] if pts.shape[0] else pts
            parts.append(downsample(pts, p.num_points, self._rng))
        b = [x for x in self._baselines.values() if math.isfinite(x.rmse)]
        sigma = float(np.median([x.rmse for x in b])) if b else 0.0015
        return build_layer(np.concatenate(parts), ref.T_C0_P, T_C0_fork, footprint, sigma, self.registration, p, c.below_top)


    def _check_load(self, bundle: "_Bundle", state: ForkState, prior: np.ndarray | None, estimate: TrackingEstimate) -> TrackingEstimate:
        """The load check on the estimate ``_track`` chose (once per update, after the guesses):
        the pallet layer registered from that fit (where the last layer fit sat relative to
        it), the load's verdict added; where the load has moved on the pallet (the layer and
        the joint fit more than ``takeover`` apart, or the load counted as moved) the
        estimate is the layer's own fit (:meth:`_layer_estimate`); where they disagree beyond
        the layer's noise and the layer is too loose to be the estimate, neither is used
        (``unjudged``: the controller waits). The pallet resting
        (``prior``: withdrawal), the check does not run: the joint fit is the estimate, or,
        once the load moved, the layer's fit for the pallet's position
        (:meth:`_resting_layer`)."""
        layer, p = self._layer, self.pallet_layer_params
        reg = self._last_registration  # the fit behind ``estimate``
        if layer is None or reg is None:
            return estimate
        if not (estimate.valid or (estimate.reason or "").startswith("integrity check failed")):
            return estimate  # no fit to start from
        if layer.reference is None:
            return _with_check(estimate, load_check(None, p, layer.reason))
        ref = self.reference
        T_C_fork = self.kinematics.T_C_fork(state)
        T_C_P_pred = predict_pallet(ref.T_C0_fork, ref.T_C0_P, T_C_fork, self.kinematics.T_o_rgbd(state), prior)
        watch = self._watch
        if prior is not None:  # resting (withdrawal): only the pallet's position is used, the drag check's
            return estimate if watch.moved is None else self._resting_layer(bundle, state, estimate, T_C_fork, T_C_P_pred)
        guess = watch.guess(reg.T_C_P, T_C_fork, estimate.valid)
        measured = self._measure_layer(bundle, guess)
        fit = None
        if measured.shape[0] >= p.min_points:
            fit = LayerFit.of(register(layer.reference, measured, guess, self.registration, T_C_P_pred), reg.T_C_P,
                              self.registration.free_indices, p, self.gates.min_fitness, watch.offset())
        why = fit.note if fit is not None else f"only {measured.shape[0]} points of the pallet's own surfaces in this frame"
        check = load_check(fit, p, None if fit is not None else why)
        watch.count(check)
        if fit is not None and fit.usable:
            verdict = watch.verdict(fit, reg.T_C_P, T_C_fork)
            if verdict == TAKE_OVER:
                return self._layer_estimate(fit, state, T_C_fork, T_C_P_pred)
            estimate = replace(_with_check(estimate, check), load_shift=fit.load_shift)
            if verdict == AGREE or not estimate.valid:
                return estimate
            # SUSPECT: the joint fit may follow a lean the layer is too loose to be the estimate
            # for (sweep-tall seed 15 run 36: valid and 0.36 deg off, its check 25 sigma wide)
            why = (f"the fit of pallet and load is pitched {math.degrees(fit.load_shift):+.2f} deg off the pallet's own "
                   f"surfaces, beyond their noise, and their fit is too loose to be the estimate (pitch std "
                   f"{math.degrees(fit.pitch_std):.4f} deg > {math.degrees(LAYER_ESTIMATE_STD_SHARE * p.max_pitch_std):.4f} deg)")
        else:
            estimate = _with_check(estimate, check)
            if not estimate.valid:
                return estimate
            if watch.moved is not None:
                # the load was seen to move on the pallet, and now nothing can tell them apart
                why = f"the load moved on the pallet ({watch.moved}); now {why}"
            elif self._required_by is not None:
                # a fit of pallet and load the check must judge and cannot: a lean now would go unseen
                why = f"the load check ({self._required_by}) cannot judge this frame: {why}"
            else:
                return estimate
        # the controller stops the fork and waits for a frame the check can judge
        return TrackingEstimate.invalid(why, integrity=estimate.integrity, unjudged=True, load_shift=estimate.load_shift,
                                        **_numbers(estimate))

    def _resting_layer(self, bundle: "_Bundle", state: ForkState, estimate: TrackingEstimate, T_C_fork: np.ndarray,
                       T_C_P_pred: np.ndarray) -> TrackingEstimate:
        """Withdrawal after the load moved: the estimate is the pallet layer's fit with its
        pitch and roll held at the resting pallet's prior (the prediction), for its position,
        which is all the drag check uses. Seen from a reversing truck the layer is mostly the
        deck's near edge, pitch its weakest direction: a free pitch fell into minima 3-6 deg
        and 30-60 mm off in half the frames of sweep-tall run 9 (mostly the sensor-ordered
        coarse stage, :meth:`_shuffled`), caught as too loose, and six in a row halted a
        withdrawal that was going well. With the points shuffled a free pitch works too
        (runs 9 and 60 re-run at 47e814c: both complete, the same drag, 0.34 and 0.05 mm); held,
        the resting estimates' pitch is the prior's (run 9's worst valid error 0.147 deg
        against 0.191 free), and it is the simpler problem."""
        p, layer, moved = self.pallet_layer_params, self._layer, self._watch.moved
        held = replace(self.registration, locked_dofs=tuple(sorted(set(self.registration.locked_dofs) | {"pitch", "roll"})))
        measured = self._measure_layer(bundle, T_C_P_pred)
        if measured.shape[0] < p.min_points:
            return TrackingEstimate.invalid(f"the load moved on the pallet ({moved}); now only {measured.shape[0]} points of the "
                                            "pallet's own surfaces in this frame", **_numbers(estimate))
        reg = register(layer.reference, measured, T_C_P_pred, held, T_C_P_pred)
        resting = "the pallet rests: its own surfaces, pitch and roll held at its prior"
        check = Check("pallet", float("nan"), float("nan"), applicable=False, note=resting)
        return self._pallet_estimate(reg, held, T_C_P_pred, state, T_C_fork, check, f"the load moved on the pallet; {resting}")

    def _layer_estimate(self, fit: LayerFit, state: ForkState, T_C_fork: np.ndarray, T_C_P_pred: np.ndarray) -> TrackingEstimate:
        """The estimate from the pallet's own surfaces alone: the load moved on the pallet
        (or is moving), so the joint fit follows the load; the layer's fit passes the same
        gates and the same precision limits as any fit, and a pitch std of at most
        ``LAYER_ESTIMATE_STD_SHARE`` of the check's limit; short of that it is ``unjudged``
        (nothing else can judge the pallet now: the controller waits for a better frame)."""
        moved = f"the load has moved on the pallet: the fit of pallet and load is pitched {math.degrees(fit.load_shift):+.2f} deg off it"
        limit = LAYER_ESTIMATE_STD_SHARE * self.pallet_layer_params.max_pitch_std
        check = Check("pallet", fit.pitch_std, limit,
                      note=f"{moved}; the estimate is the pallet's own surfaces' (pitch std {math.degrees(fit.pitch_std):.3f} deg, "
                      f"limit {math.degrees(limit):.3f})")
        return self._pallet_estimate(replace(fit.registration, T_C_P=fit.T_C_P), self.registration, T_C_P_pred, state, T_C_fork,
                                     check, f"{moved}; the pallet's own surfaces", unjudged=True, load_shift=fit.load_shift)

    def _pallet_estimate(self, reg, params, T_C_P_pred: np.ndarray, state: ForkState, T_C_fork: np.ndarray, check: Check,
                         what: str, *, unjudged: bool = False, **extra) -> TrackingEstimate:
        """The estimate from a fit of the pallet layer (``reg``, solved with ``params``: its
        free DoFs) with ``check`` as its integrity: the gates of any fit, then its precision
        (the tracker's limits on the free DoFs), then ``check`` (a pitch std over its limit
        fails it). ``what`` heads every reason; an imprecise fit is invalid, ``unjudged``
        if asked."""
        numbers, rejected = gate_fit(reg, T_C_P_pred, self.gates, params.max_iterations, len(self._layer.reference))
        if rejected is not None:
            return replace(rejected, reason=f"{what}: {rejected.reason}", surfaces="pallet", **extra)
        estimate = self._estimate(reg.T_C_P, state, T_C_fork, Integrity.of((check,)), numbers, surfaces="pallet", **extra)
        why = _imprecise(estimate, params.free_indices, self.max_pitch_std, self.max_z_std)
        if why is None and check.failed:
            why = f"pitch std {math.degrees(check.value):.3f} deg > {math.degrees(check.threshold):.3f} deg"
        if why is None:
            return estimate
        return TrackingEstimate.invalid(f"{what}: too imprecise: {why}", integrity=estimate.integrity, surfaces="pallet",
                                        unjudged=unjudged, **extra, **_numbers(estimate))

    def _measure_layer(self, source: "_Bundle", T_C_P: np.ndarray) -> np.ndarray:
        """The frames' points of the pallet layer around the joint fit, off the load's footprint."""
        p, layer = self.pallet_layer_params, self._layer
        out = []
        for i in source:  # each sensor draws enough for num_points off the footprint
            name = i.sensor.name
            want = int(math.ceil(p.num_points / max(self._layer_keep.get(name, 0.5), 0.05)))
            ((_, pts),) = self._crops(_Bundle((i,)), T_C_P, layer.box_P, self._layer_fractions, want)
            kept = layer.keep(pts, T_C_P)
            if pts.shape[0]:
                self._layer_keep[name] = kept.shape[0] / pts.shape[0]
            out.append(downsample(kept, p.num_points, self._rng))
        return self._shuffled(out)
