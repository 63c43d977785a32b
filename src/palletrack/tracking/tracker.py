"""The pallet tracker: one call per frame.

``start(points_C, state)`` at the beginning of the descent keeps the cropped, downsampled
pallet as the reference (KD-tree and normals built once); ``update(points_C, state)``
predicts where the fork has carried it, crops the frame around that prediction, registers
the crop onto the reference and returns a :class:`TrackingEstimate`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from ..kinematics import CameraIntrinsics, ForkState, OrientedBox, TruckKinematics, se3
from .estimate import TrackingEstimate
from .extract import pallet_motion
from .inputs import as_points, check_pose, check_state
from .prediction import predict_pallet
from .reference import Reference, build_reference
from .registration import Registration, RegistrationParams, register
from .sampling import DenoiseParams, sample_crop_with_share

__all__ = ["PalletTracker", "TrackerNotStarted", "TooFewPoints", "CropSettings", "Gates"]


class TrackerNotStarted(RuntimeError):
    """``update`` was called before ``start`` (or after ``reset``)."""


class TooFewPoints(ValueError):
    """``start`` found too few points in the pallet's box to track."""

    def __init__(self, found: int, needed: int):
        self.found = found
        self.needed = needed
        super().__init__(f"cannot start tracking: the pallet's box holds {found} valid points, need at least {needed}")


@dataclass(frozen=True)
class CropSettings:
    """Where to look for the pallet (m).

    At ``start``: the box from ``below_top`` under the carried pallet's top surface to
    ``above_top`` over it, its footprint grown by ``margin``. At ``update``: the reference's
    footprint (in the pallet frame) grown by ``track_margin``, from the reference's lowest
    point to ``above_top + track_margin``, placed at the guessed pallet pose.
    ``denoise``: edge-aware smoothing of organized clouds (None: off).
    """

    above_top: float
    below_top: float
    margin: float
    track_margin: float
    denoise: DenoiseParams | None = DenoiseParams()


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
        c = crop_settings
        self._start_box_fork = kinematics.pallet_box_fork(c.above_top, c.below_top, c.margin)
        self._T_fork_pallet = kinematics.T_fork_pallet
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the reference; ``update`` raises until the next ``start``."""
        self._reference: Reference | None = None
        self._state0: ForkState | None = None
        self._pallet_pitch0 = float("nan")
        self._track_box_P: OrientedBox | None = None
        self._T_fork_P_last: np.ndarray | None = None  # last valid estimate of the pallet on the fork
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

    def start_box_C(self, state: ForkState) -> OrientedBox:
        """The box cropped at ``start``, in the camera frame, for a fork state."""
        return self._start_box_fork.expressed_in(self.kinematics.T_C_fork(state), "C")

    def track_box_C(self, T_C_P: np.ndarray) -> OrientedBox:
        """The box cropped at ``update`` for a (guessed) pallet pose in the camera frame."""
        if self._track_box_P is None:
            raise TrackerNotStarted("no reference: call start() first")
        return self._track_box_P.expressed_in(T_C_P, "C")

    def _tracking_box(self, ref: Reference) -> OrientedBox:
        """The update crop in the pallet frame: the reference's footprint grown by
        ``track_margin``, from the reference's lowest point up to the start box's top plus
        ``track_margin``. It does not grow downwards: the pallet only ever sits higher than
        the fork carries it, and what lies below the reference (the floor) must stay out."""
        lo, hi = ref.bounds()
        m = self.crop_settings.track_margin
        lo = np.array([lo[0] - m, lo[1] - m, lo[2]])
        hi = np.array([hi[0] + m, hi[1] + m, max(hi[2], self.crop_settings.above_top) + m])
        return OrientedBox(se3.translation(*((lo + hi) / 2.0)), (hi - lo) / 2.0, "pallet")

    # ------------------------------------------------------------------ API
    def start(self, points_C: np.ndarray, state: ForkState) -> None:
        """Keep the pallet in this frame as the reference (pallet assumed flat on the fork).

        Raises :class:`TooFewPoints` if the box holds fewer than ``gates.min_points`` valid
        points, :class:`~palletrack.tracking.MalformedInput` (a ``ValueError``; a
        ``TypeError`` too for a wrong type or dtype) for a malformed cloud or state.
        """
        as_points(points_C)
        check_state(state)
        self.reset()
        kin = self.kinematics
        points_C0, _ = sample_crop_with_share(
            points_C, self.start_box_C(state), self.camera, self.num_points, self._rng, self.crop_settings.denoise, 4.0
        )
        if points_C0.shape[0] < self.gates.min_points:
            raise TooFewPoints(points_C0.shape[0], self.gates.min_points)
        T_C0_fork = kin.T_C_fork(state)
        ref = build_reference(points_C0, T_C0_fork @ self._T_fork_pallet, T_C0_fork, self.registration)
        self._track_box_P = self._tracking_box(ref)
        self._reference = ref
        self._state0 = state
        self._pallet_pitch0 = se3.pitch(kin.T_o_pallet(state))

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
        ref = self.reference  # raises before start
        T_C_fork = self.kinematics.T_C_fork(state)
        T_C_P_pred = predict_pallet(ref.T_C0_fork, ref.T_C0_P, T_C_fork, self.kinematics.T_o_rgbd(state), prior_T_o_pallet)
        carried = prior_T_o_pallet is None
        guesses = []
        if carried and self.warm_start and self._T_fork_P_last is not None:
            guesses.append(T_C_fork @ self._T_fork_P_last)
        guesses.append(T_C_P_pred)
        estimate = None
        for T_C_P_guess in guesses:
            estimate = self._attempt(points_C, state, T_C_fork, T_C_P_pred, T_C_P_guess)
            if estimate.valid:
                break
        assert estimate is not None
        if estimate.valid and carried:  # the warm start follows the pallet on the fork
            self._T_fork_P_last = se3.invert(T_C_fork) @ estimate.T_C_correction @ T_C_P_pred
        return _with_elapsed(estimate, time.perf_counter() - t0)

    # ------------------------------------------------------------------ internals
    def _measure(self, points_C: np.ndarray, T_C_P_guess: np.ndarray) -> np.ndarray:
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
        return points

    def _attempt(self, points_C, state, T_C_fork, T_C_P_pred, T_C_P_guess) -> TrackingEstimate:
        ref = self.reference
        gates = self.gates
        measured = self._measure(points_C, T_C_P_guess)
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
        if reg.reason is None and self._box_moved(T_C_P_guess, reg.T_C_P) > 0.5 * self.crop_settings.track_margin:
            measured2 = self._measure(points_C, reg.T_C_P)
            if measured2.shape[0] >= gates.min_points:
                measured = measured2
                reg2 = register(ref, measured, reg.T_C_P, self.registration, T_C_P_pred)
                reg = replace(reg2, iterations=reg.iterations + reg2.iterations)
        return self._judge(reg, state, T_C_fork, T_C_P_pred)

    def _box_moved(self, T_C_P_a: np.ndarray, T_C_P_b: np.ndarray) -> float:
        corners = self._track_box_P.corners()
        a = se3.transform_points(T_C_P_a, corners)
        b = se3.transform_points(T_C_P_b, corners)
        return float(np.max(np.linalg.norm(a - b, axis=1)))

    def _judge(self, reg: Registration, state: ForkState, T_C_fork, T_C_P_pred) -> TrackingEstimate:
        gates = self.gates
        T_C_correction = reg.T_C_P @ se3.invert(T_C_P_pred)
        numbers = dict(
            T_C_correction=T_C_correction,
            fitness=reg.fitness,
            inlier_rmse=reg.inlier_rmse,
            iterations=reg.iterations,
            converged=reg.converged,
            num_measured=reg.num_measured,
            num_reference=len(self.reference),
            information=reg.information,
        )
        if reg.reason is not None:
            return TrackingEstimate.invalid(f"registration failed: {reg.reason}", **numbers)
        if not np.all(np.isfinite(T_C_correction)):
            return TrackingEstimate.invalid("registration diverged: non-finite transform", **numbers)
        shift = float(np.linalg.norm(T_C_correction[:3, 3]))
        angle = se3.rotation_angle(T_C_correction)
        if shift > gates.max_correction_translation or angle > gates.max_correction_rotation:
            return TrackingEstimate.invalid(
                f"registration diverged: correction of {1000 * shift:.0f} mm / {math.degrees(angle):.1f} deg "
                f"exceeds {1000 * gates.max_correction_translation:.0f} mm / "
                f"{math.degrees(gates.max_correction_rotation):.1f} deg",
                **numbers,
            )
        if not reg.converged:
            return TrackingEstimate.invalid(
                f"ICP did not converge within {self.registration.max_iterations} iterations per stage", **numbers
            )
        if reg.fitness < gates.min_fitness:
            return TrackingEstimate.invalid(f"fitness {reg.fitness:.2f} below the floor {gates.min_fitness:.2f}", **numbers)
        motion = pallet_motion(reg.T_C_P, self.kinematics.T_o_rgbd(state), T_C_fork, self._T_fork_pallet, self._pallet_pitch0)
        return TrackingEstimate(
            valid=True,
            relative_tilt=motion.relative_tilt,
            pallet_tilt_change=motion.pallet_tilt_change,
            height_offset=motion.height_offset,
            relative_roll=motion.relative_roll,
            T_o_pallet=motion.T_o_pallet,
            **numbers,
        )


def _with_elapsed(estimate: TrackingEstimate, elapsed_s: float) -> TrackingEstimate:
    return replace(estimate, elapsed_s=elapsed_s)
