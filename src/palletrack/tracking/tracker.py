"""The pallet tracker: one call per frame.

``start(points_C, state)`` at the beginning of the descent measures where the pallet sits
on the fork (:mod:`~palletrack.tracking.placement`) and the load's extent, keeps the
cropped, downsampled pallet and load as the reference (KD-tree and normals built once) and
measures how well the frame fits its own reference (the integrity baseline);
``update(points_C, state)`` predicts where the fork has carried it (or takes the resting
pallet's pose, ``prior_T_o_pallet``), crops the frame around that prediction, registers the
crop onto the reference, judges the fit (gates, then the integrity checks) and returns a
:class:`TrackingEstimate`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from ..kinematics import CameraIntrinsics, ForkState, OrientedBox, TruckKinematics, se3
from .crop import CropSettings, LoadExtent, measure_load_extent, seen_at_start, tracking_box
from .estimate import TrackingEstimate
from .extract import pallet_motion
from .inputs import as_points, check_pose, check_state
from .integrity import Baseline, IntegrityParams, baseline_fit, check_integrity
from .pallet_layer import LoadCheckUnavailable, tall_load
from .placement import Placement, PlacementParams, measure_placement, nominal_placement
from .prediction import predict_pallet
from .reference import Reference, build_reference
from .registration import Registration, RegistrationParams, register
from .sampling import crop, sample_crop_with_share
from .tines import off_tines

__all__ = ["PalletTracker", "TrackerNotStarted", "TooFewPoints", "CropSettings", "Gates", "gate_fit"]


#: Why one camera cannot check a tall load (:class:`PalletTracker`'s ``tall_load``).
_ONE_CAMERA = ("one camera (the mast camera) sees too little of the pallet's own surfaces beside a load to check it; "
               "add a sensor that sees the deck beside the load (src/palletrack/configs/mast-guard.yaml), or accept "
               "tracking on the fit of pallet and load with tracker.load_check_required_above_m: null")


class TrackerNotStarted(RuntimeError):
    """``update`` was called before ``start`` (or after ``reset``)."""


class TooFewPoints(ValueError):
    """``start`` found too few points in the pallet's box to track."""

    def __init__(self, found: int, needed: int):
        self.found = found
        self.needed = needed
        super().__init__(f"cannot start tracking: the pallet's box holds {found} valid points, need at least {needed}")


@dataclass(frozen=True)
class Gates:
    """When a frame's estimate is not trusted: fewer than ``min_points`` measured points,
    ``fitness`` below ``min_fitness``, ICP not converged, or a correction larger than
    ``max_correction_translation`` (m) / ``max_correction_rotation`` (rad) (diverged)."""

    min_points: int
    min_fitness: float
    max_correction_translation: float
    max_correction_rotation: float


class PalletTracker:
    """ICP pallet tracker (paper section "Pallet tracking using ICP").

    Build it with :func:`palletrack.tracking.make_tracker` from the config, or directly
    with explicit components. Not thread-safe; one instance per camera.

    ``num_points`` reference points are kept at ``start``; each ``update`` registers
    ``num_measured_points`` points of the frame. ``warm_start``: start each registration
    from the last valid estimate of the pallet on the fork (else from the fork-carried
    prediction alone, which is also the fallback when the warm start fails).
    ``placement``: how ``start`` measures the pallet's placement on the fork (None: take
    the configured one). ``tall_load``: a load measured at ``start`` higher than this above
    the deck (m; or whose top is not seen) needs the load check (:func:`.pallet_layer.tall_load`),
    which one camera cannot build: ``start`` raises :class:`LoadCheckUnavailable` (None:
    tracked on the fit of pallet and load, at any height).
    """

    def __init__(
        self,
        kinematics: TruckKinematics,
        camera: CameraIntrinsics | None,
        *,
        num_points: int,
        num_measured_points: int,
        seed: int,
        crop_settings: CropSettings,
        registration: RegistrationParams,
        gates: Gates,
        warm_start: bool = True,
        integrity: IntegrityParams = IntegrityParams(),
        placement: PlacementParams | None = PlacementParams(),
        tall_load: float | None = None,
    ):
        if min(num_points, num_measured_points) < gates.min_points:
            raise ValueError("num_points and num_measured_points must be >= gates.min_points")
        self.kinematics = kinematics
        self.camera = camera
        self.num_points = int(num_points)
        self.num_measured_points = int(num_measured_points)
        self.seed = seed
        self.crop_settings = crop_settings
        self.registration = registration
        self.gates = gates
        self.warm_start = warm_start
        self.integrity = integrity
        if tall_load is not None and not tall_load > 0:
            raise ValueError("tall_load must be > 0 (m) or None")
        self.tall_load = tall_load
        c = crop_settings
        # the column searched at start: up to column_height (adaptive), else the fixed crop's
        # top, where a load that reaches it counts as not seen (tall_load)
        self._column_height = c.column_height if c.adaptive else c.above_top
        self._start_box_fork = kinematics.pallet_box_fork(self._column_height, c.below_top, c.margin)
        self.placement_params = placement
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the reference; ``update`` raises until the next ``start``."""
        self._reference: Reference | None = None
        self._placement: Placement = nominal_placement(self.kinematics, "not started")
        self._state0: ForkState | None = None
        self._pallet_pitch0 = float("nan")
        self._track_box_P: OrientedBox | None = None
        self._load_extent: LoadExtent | None = None
        self._last_registration: Registration | None = None
        self._baseline: Baseline | None = None
        self._T_fork_P_last: np.ndarray | None = None  # last fit of the pallet on the fork (the warm start)
        self._inside_fraction = 0.25  # share of the crop window's pixels in the box, learnt per frame
        self._rng = np.random.default_rng(self.seed)

    @property
    def started(self) -> bool:
        """True between ``start`` and ``reset``."""
        return self._reference is not None

    @property
    def reference(self) -> Reference:
        if self._reference is None:
            raise TrackerNotStarted("no reference: call start() first")
        return self._reference

    @property
    def start_state(self) -> ForkState | None:
        return self._state0

    @property
    def placement(self) -> Placement:
        """Where ``start`` found the pallet on the fork (the configured placement, with a
        reason, before ``start`` or when it could not measure it)."""
        return self._placement

    @property
    def load_extent(self) -> LoadExtent | None:
        """The load's extent measured at ``start`` (None before, or with a fixed crop and no
        ``tall_load``)."""
        return self._load_extent

    @property
    def baseline(self) -> Baseline | None:
        """How well the start frame fits its own reference (the integrity checks' yardstick)."""
        return self._baseline

    @property
    def last_registration(self) -> Registration | None:
        """The registration behind the last ``update``'s estimate (diagnostics)."""
        return self._last_registration

    def start_box_C(self, state: ForkState) -> OrientedBox:
        """The box searched at ``start`` (the pallet's column with adaptive cropping), in the
        camera frame, for a fork state, at the configured placement (``start`` moves it onto
        the measured one)."""
        return self._start_box_fork.expressed_in(self.kinematics.T_C_fork(state), "C", check=False)

    def track_box_C(self, T_C_P: np.ndarray) -> OrientedBox:
        """The box cropped at ``update`` for a (guessed) pallet pose in the camera frame."""
        if self._track_box_P is None:
            raise TrackerNotStarted("no reference: call start() first")
        return self._track_box_P.expressed_in(T_C_P, "C", check=False)

    # ------------------------------------------------------------------ API
    def start(self, points_C: np.ndarray, state: ForkState) -> Placement:
        """Keep the pallet in this frame as the reference (pallet assumed flat on the fork)
        and return where it sits on the fork (:attr:`placement`): the carried pose that
        ``height_offset``, ``relative_tilt`` and ``relative_roll`` are measured against.

        Raises :class:`TooFewPoints` if the box holds fewer than ``gates.min_points`` valid
        points, :class:`LoadCheckUnavailable` for a tall load (``tall_load``), :class:`~palletrack.tracking.MalformedInput` (a ``ValueError``; a
        ``TypeError`` too for a wrong type or dtype) for a malformed cloud or state.
        """
        as_points(points_C)
        check_state(state)
        self.reset()
        kin = self.kinematics
        c = self.crop_settings
        T_C0_fork = kin.T_C_fork(state)
        placement = nominal_placement(kin, "not measured (tracker built without placement parameters)")
        if self.placement_params is not None:
            placement = measure_placement(points_C, T_C0_fork, kin, self.camera, lambda p: self._off_tines(p, T_C0_fork, mask=True),
                                          self.placement_params)
        T_C0_P = T_C0_fork @ placement.T_fork_pallet
        T_C0_boxes = T_C0_P @ se3.invert(kin.T_fork_pallet)  # the configured boxes, moved onto the pallet found
        box_C = self._start_box_fork.expressed_in(T_C0_boxes, "C")
        top, extent = c.above_top, None
        if c.adaptive or self.tall_load is not None:
            extent = measure_load_extent(crop(points_C, box_C, self.camera), T_C0_P, self._column_height, self.camera)
        required_by = tall_load(extent, self.tall_load)
        if required_by is not None:
            raise LoadCheckUnavailable(_ONE_CAMERA, required_by)
        if c.adaptive:
            top = extent.top + c.load_margin
            box_C = kin.pallet_box_fork(top, c.below_top, c.margin).expressed_in(T_C0_boxes, "C")
        points_C0, _ = sample_crop_with_share(points_C, box_C, self.camera, self.num_points, self._rng, c.denoise, 4.0)
        points_C0 = self._off_tines(points_C0, T_C0_fork)
        if points_C0.shape[0] < self.gates.min_points:
            raise TooFewPoints(points_C0.shape[0], self.gates.min_points)
        ref = build_reference(points_C0, T_C0_P, T_C0_fork, self.registration)
        self._track_box_P = tracking_box(ref.bounds(), top, c.track_margin)
        self._load_extent = extent
        self._reference = ref
        if self.integrity.enabled:  # a second sample of the start frame, as an update would crop it
            second, _ = sample_crop_with_share(
                points_C, self.track_box_C(T_C0_P), self.camera, self.num_measured_points, np.random.default_rng(self.seed + 1), c.denoise, 4.0
            )
            second = self._off_tines(second, T_C0_fork)
            self._baseline = baseline_fit(ref, second, self.registration.fine_max_correspondence, self.registration.num_threads)
        self._state0 = state
        self._placement = placement
        self._pallet_pitch0 = se3.pitch(kin.T_o_fork(state) @ placement.T_fork_pallet)
        return placement

    def update(
        self, points_C: np.ndarray, state: ForkState, *, prior_T_o_pallet: np.ndarray | None = None
    ) -> TrackingEstimate:
        """Estimate the pallet's pose, and its tilt and height relative to the fork, in this frame.

        The prediction (where the crop is placed and registration starts, and what the
        locked degrees of freedom are held to) is the pallet carried by the fork since
        ``start``; with ``prior_T_o_pallet`` (4x4, the pallet's pose in frame o of
        ``state``) it is that pose instead: a pallet resting on the surface while the fork
        withdraws, its pose at the start of withdrawal re-expressed in the current o through
        the odometry. ``relative_tilt``, ``height_offset`` and ``relative_roll`` are always
        relative to the current fork; ``T_o_pallet`` is the estimated pose, to compare with
        the prior (drag, odometry errors).

        Never raises for bad data (an empty crop, NaNs only, a pallet out of view, a
        diverged or poor fit): those give ``valid=False`` with a ``reason``. Raises
        :class:`TrackerNotStarted` before ``start`` and
        :class:`~palletrack.tracking.MalformedInput` for a malformed cloud or state; any
        other exception is a bug, never a bad frame.
        """
        t0 = time.perf_counter()
        as_points(points_C)
        check_state(state)
        if prior_T_o_pallet is not None:
            prior_T_o_pallet = check_pose(prior_T_o_pallet, "prior_T_o_pallet")
        return self._track(points_C, state, prior_T_o_pallet, t0)

    # ------------------------------------------------------------------ internals
    def _track(self, source, state: ForkState, prior_T_o_pallet: np.ndarray | None, t0: float) -> TrackingEstimate:
        """``update`` after its checks. ``source`` is what :meth:`_measure` crops: here the
        frame's points in C (:class:`~palletrack.tracking.multi.MultiSensorTracker` passes
        the frames of several sensors)."""
        ref = self.reference  # raises before start
        T_C_fork = self.kinematics.T_C_fork(state)
        T_C_P_pred = predict_pallet(ref.T_C0_fork, ref.T_C0_P, T_C_fork, self.kinematics.T_o_rgbd(state), prior_T_o_pallet)
        carried = prior_T_o_pallet is None
        guesses = []
        if carried and self.warm_start and self._T_fork_P_last is not None:
            guesses.append(T_C_fork @ self._T_fork_P_last)
        guesses.append(T_C_P_pred)
        estimate = None
        flagged = None  # the first fit that met the gates but failed an integrity check
        for T_C_P_guess in guesses:
            estimate = self._attempt(source, state, T_C_fork, T_C_P_pred, T_C_P_guess)
            if estimate.valid:
                break
            if flagged is None and estimate.integrity.checks:
                flagged = estimate
        assert estimate is not None
        # The warm start follows the pallet on the fork: the last fit that met the gates,
        # whether or not it passed the integrity checks (it is only where the next frame's
        # registration starts; that fit is judged on its own, the prediction as fallback).
        warm = estimate if estimate.valid else flagged
        if warm is not None and carried:
            self._T_fork_P_last = se3.invert(T_C_fork) @ warm.T_C_correction @ T_C_P_pred
        return _with_elapsed(estimate, time.perf_counter() - t0)

    def _off_tines(self, points_C: np.ndarray, T_C_fork: np.ndarray, *, mask: bool = False) -> np.ndarray:
        g = self.kinematics.geometry
        keep = off_tines(points_C, T_C_fork, g.tine_length, g.tine_width, g.tine_thickness, g.tine_spacing)
        return keep if mask else points_C[keep]

    def _measure(self, points_C: np.ndarray, T_C_P_guess: np.ndarray, T_C_fork: np.ndarray) -> np.ndarray:
        # Draw about 1.3x as many pixels as the last frame's share of in-box pixels needs.
        oversample = float(np.clip(1.3 / max(self._inside_fraction, 1e-3), 1.5, 50.0))
        points, fraction = sample_crop_with_share(
            points_C,
            self.track_box_C(T_C_P_guess),
            self.camera,
            self.num_measured_points,
            self._rng,
            self.crop_settings.denoise,
            oversample,
        )
        if np.isfinite(fraction) and fraction > 0:
            self._inside_fraction = fraction
        if self.camera is not None:  # only material the start frame could have seen
            T_C0_C = self.reference.T_C0_P @ se3.invert(T_C_P_guess)
            points = points[seen_at_start(points, T_C0_C, self.camera.min_depth + self.crop_settings.range_margin)]
        return self._off_tines(points, T_C_fork)

    def _attempt(self, points_C, state, T_C_fork, T_C_P_pred, T_C_P_guess) -> TrackingEstimate:
        ref = self.reference
        gates = self.gates
        measured = self._measure(points_C, T_C_P_guess, T_C_fork)
        n = measured.shape[0]
        if n < gates.min_points:
            what = "no valid points" if n == 0 else f"only {n} valid points"
            return TrackingEstimate.invalid(
                f"too few points in the pallet's box ({what}, need {gates.min_points}): "
                "empty or invalid frame, or the pallet is out of view",
                num_measured=n,
                num_reference=len(ref),
            )
        reg = register(ref, measured, T_C_P_guess, self.registration, T_C_P_pred)
        # The crop was placed at the guess; if the pallet turned out far from it, crop again
        # around the estimate so that the whole reference region takes part.
        if reg.reason is None and self._box_moved(T_C_P_guess, reg.T_C_P) > self._recrop_distance():
            measured2 = self._measure(points_C, reg.T_C_P, T_C_fork)
            if measured2.shape[0] >= gates.min_points:
                measured = measured2
                reg2 = register(ref, measured, reg.T_C_P, self.registration, T_C_P_pred)
                reg = replace(reg2, iterations=reg.iterations + reg2.iterations)
        return self._judge(reg, state, T_C_fork, T_C_P_pred)

    def _recrop_distance(self) -> float:
        """A fit that moved the crop box's corners further than this from the guess is
        cropped again around the fit (m)."""
        return 0.5 * self.crop_settings.track_margin

    def _box_moved(self, T_C_P_a: np.ndarray, T_C_P_b: np.ndarray) -> float:
        corners = self._track_box_P.corners()
        a = se3.transform_points(T_C_P_a, corners)
        b = se3.transform_points(T_C_P_b, corners)
        return float(np.max(np.linalg.norm(a - b, axis=1)))

    def _judge(self, reg: Registration, state: ForkState, T_C_fork, T_C_P_pred) -> TrackingEstimate:
        self._last_registration = reg
        numbers, rejected = gate_fit(reg, T_C_P_pred, self.gates, self.registration.max_iterations, len(self.reference))
        if rejected is not None:
            return rejected
        range_ratio = float(np.linalg.norm(reg.T_C_P[:3, 3]) / max(np.linalg.norm(self.reference.T_C0_P[:3, 3]), 1e-6))
        integrity = check_integrity(reg.residuals, reg.inlier_rmse, self.reference, self._baseline, self.registration,
                                    self.integrity, range_ratio)
        if not integrity.ok:
            return TrackingEstimate.invalid(f"integrity check failed: {integrity.reason}", integrity=integrity, **numbers)
        return self._estimate(reg.T_C_P, state, T_C_fork, integrity, numbers)

    def _estimate(self, T_C_P: np.ndarray, state: ForkState, T_C_fork, integrity, numbers: dict, **extra) -> TrackingEstimate:
        """The valid estimate of a fit that passed: the pallet at ``T_C_P`` relative to the fork."""
        motion = pallet_motion(T_C_P, self.kinematics.T_o_rgbd(state), T_C_fork, self._placement.T_fork_pallet, self._pallet_pitch0)
        return TrackingEstimate(
            valid=True,
            relative_tilt=motion.relative_tilt,
            pallet_tilt_change=motion.pallet_tilt_change,
            height_offset=motion.height_offset,
            relative_roll=motion.relative_roll,
            T_o_pallet=motion.T_o_pallet,
            integrity=integrity,
            **numbers,
            **extra,
        )


def gate_fit(reg: Registration, T_C_P_pred: np.ndarray, gates: Gates, max_iterations: int, num_reference: int
             ) -> tuple[dict, TrackingEstimate | None]:
    """A fit's figures for its estimate, and the invalid estimate when it fails a gate
    (failed, diverged, a correction too large, not converged, fitness below the floor),
    else None."""
    T_C_correction = reg.T_C_P @ se3.invert(T_C_P_pred)
    numbers = dict(
        T_C_correction=T_C_correction,
        fitness=reg.fitness,
        inlier_rmse=reg.inlier_rmse,
        iterations=reg.iterations,
        converged=reg.converged,
        num_measured=reg.num_measured,
        num_reference=num_reference,
        information=reg.information,
    )
    if reg.reason is not None:
        return numbers, TrackingEstimate.invalid(f"registration failed: {reg.reason}", **numbers)
    if not np.all(np.isfinite(T_C_correction)):
        return numbers, TrackingEstimate.invalid("registration diverged: non-finite transform", **numbers)
    shift = float(np.linalg.norm(T_C_correction[:3, 3]))
    angle = se3.rotation_angle(T_C_correction)
    if shift > gates.max_correction_translation or angle > gates.max_correction_rotation:
        return numbers, TrackingEstimate.invalid(
            f"registration diverged: correction of {1000 * shift:.0f} mm / {math.degrees(angle):.1f} deg "
            f"exceeds {1000 * gates.max_correction_translation:.0f} mm / "
            f"{math.degrees(gates.max_correction_rotation):.1f} deg",
            **numbers,
        )
    if not reg.converged:
        return numbers, TrackingEstimate.invalid(f"ICP did not converge within {max_iterations} iterations per stage", **numbers)
    if reg.fitness < gates.min_fitness:
        return numbers, TrackingEstimate.invalid(f"fitness {reg.fitness:.2f} below the floor {gates.min_fitness:.2f}", **numbers)
    return numbers, None


def _with_elapsed(estimate: TrackingEstimate, elapsed_s: float) -> TrackingEstimate:
    return replace(estimate, elapsed_s=elapsed_s)
