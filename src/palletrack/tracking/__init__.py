"""ICP pallet tracking (pure core: arrays in, dataclasses out).

Two levels:

- :func:`make_tracker` ``(cfg)`` builds a :class:`PalletTracker`: ``start(points_C, state)``
  at the beginning of the descent, ``update(points_C, state) -> TrackingEstimate`` per frame;
  :func:`make_multi_tracker` a :class:`MultiSensorTracker` on every configured sensor
  (``start_frames`` / ``update_frames`` with a :class:`SensorFrame` per sensor);
- the steps it chains (:mod:`palletrack.tracking.steps` gathers them from their modules):
  :func:`crop`, :func:`downsample` (or both at once, :func:`sample_crop`),
  :func:`predict_pallet` (:func:`predict`), :func:`build_reference`, :func:`register`,
  :func:`pallet_motion` (:func:`extract`).

A malformed cloud or state raises :class:`MalformedInput`; a bad frame gives
``TrackingEstimate.invalid(reason)``.
"""

from __future__ import annotations

import math

from .crop import LoadExtent
from .estimate import TrackingEstimate
from .integrity import Integrity, IntegrityParams
from .frame import Frame
from .steps import (
    DOF_NAMES,
    DenoiseParams,
    MalformedInput,
    MalformedInputType,
    PalletMotion,
    Reference,
    Registration,
    RegistrationParams,
    build_reference,
    crop,
    downsample,
    extract,
    finite_points,
    pallet_motion,
    predict,
    predict_pallet,
    register,
    sample_crop,
)
from .tracker import CropSettings, Gates, PalletTracker, TooFewPoints, TrackerNotStarted
from .multi import MultiSensorTracker, SensorFrame
from .pallet_layer import PalletLayerParams

__all__ = [
    "TrackingEstimate",
    "Frame",
    "PalletTracker",
    "MultiSensorTracker",
    "SensorFrame",
    "make_multi_tracker",
    "make_config_tracker",
    "TrackerNotStarted",
    "TooFewPoints",
    "CropSettings",
    "LoadExtent",
    "Integrity",
    "IntegrityParams",
    "PalletLayerParams",
    "pallet_layer_params",
    "Gates",
    "make_tracker",
    "tracker_kwargs",
    "DOF_NAMES",
    "DenoiseParams",
    "MalformedInput",
    "MalformedInputType",
    "PalletMotion",
    "Reference",
    "Registration",
    "RegistrationParams",
    "build_reference",
    "crop",
    "downsample",
    "extract",
    "finite_points",
    "pallet_motion",
    "predict",
    "predict_pallet",
    "register",
    "sample_crop",
]


def tracker_kwargs(cfg) -> dict:
    """The explicit arguments :class:`PalletTracker` gets from a config tree (minus the
    kinematics and camera), e.g. to build a variant with one setting changed."""
    t = cfg.tracker
    return dict(
        num_points=t.num_points,
        num_measured_points=t.num_measured_points,
        seed=t.seed,
        crop_settings=CropSettings(
            above_top=t.crop_above_top_m,
            below_top=t.crop_below_top_m,
            margin=t.crop_margin_m,
            track_margin=t.track_margin_m,
            denoise=DenoiseParams(t.denoise_jump_m, t.denoise_min_support) if t.denoise_jump_m > 0 else None,
            adaptive=t.adaptive_crop,
            column_height=t.crop_column_height_m,
            load_margin=t.load_margin_m,
        ),
        registration=RegistrationParams(
            registration_type=t.registration_type,
            locked_dofs=tuple(t.locked_dofs),
            coarse_max_correspondence=t.coarse_max_correspondence_m,
            fine_max_correspondence=t.fine_max_correspondence_m,
            robust_scale=t.robust_scale_m,
            coarse_num_points=t.coarse_num_points,
            max_iterations=t.max_iterations,
            rotation_epsilon=t.rotation_epsilon,
            translation_epsilon=t.translation_epsilon_m,
            num_neighbors=t.num_neighbors,
            num_threads=t.num_threads,
        ),
        gates=Gates(
            min_points=t.min_points,
            min_fitness=t.min_fitness,
            max_correction_translation=t.max_correction_m,
            max_correction_rotation=t.max_correction,
        ),
        warm_start=t.warm_start,
        tall_load=t.load_check_required_above_m,
        integrity=IntegrityParams(
            enabled=t.integrity_checks,
            max_rmse_ratio=t.integrity_max_rmse_ratio,
            max_part_disagreement=math.radians(t.integrity_max_part_deg),
        ),
    )


def make_tracker(cfg) -> PalletTracker:
    """A :class:`PalletTracker` for the configured truck, camera and tracker settings."""
    from ..kinematics import make_camera, make_kinematics

    return PalletTracker(make_kinematics(cfg), make_camera(cfg), **tracker_kwargs(cfg))


def make_multi_tracker(cfg) -> MultiSensorTracker:
    """A :class:`MultiSensorTracker` on every configured sensor (``sensors:``, or the mast
    camera alone), the first being the reference sensor."""
    from ..kinematics import make_kinematics, make_sensors

    return MultiSensorTracker(make_kinematics(cfg), make_sensors(cfg), pallet_layer=pallet_layer_params(cfg), **tracker_kwargs(cfg))


def make_config_tracker(cfg):
    """The tracker a config asks for: with ``sensors:`` listed a :class:`MultiSensorTracker`
    on all of them, else the mast camera's :class:`PalletTracker` (:func:`make_tracker`)."""
    return make_multi_tracker(cfg) if cfg.sensors else make_tracker(cfg)


def pallet_layer_params(cfg) -> PalletLayerParams:
    """The load check's settings (``tracker.load_check*``; :mod:`.pallet_layer`)."""
    t = cfg.tracker
    return PalletLayerParams(
        enabled=t.load_check,
        num_points=t.load_check_points,
        max_pitch_std=math.radians(t.load_check_max_pitch_std_deg),
        min_disagreement=math.radians(t.load_check_min_shift_deg),
        sigmas=t.load_check_sigmas,
        takeover=math.radians(t.load_check_takeover_deg),
        required=t.load_check_required,
    )
