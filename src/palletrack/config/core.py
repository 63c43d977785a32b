"""Schemas of the core: truck, camera, pallet, tracker, controller.

YAML keys carry their unit (``_m``, ``_deg``, ``_hz``, ``_kg``, ``_s``); the models expose
radian values through properties (``truck.tilt_range``) so code stays SI/radians.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, field_validator, model_validator

from .base import ConfigModel, NonNegFloat, PosFloat, Range, SensorRange, ordered

__all__ = [
    "MastConfig",
    "CameraMountConfig",
    "TineConfig",
    "TruckConfig",
    "CameraConfig",
    "PalletConfig",
    "TrackerConfig",
    "ControllerConfig",
    "FastModeConfig",
    "LinkConfig",
]


class MastConfig(ConfigModel):
    """Inner-mast height as a two-segment piecewise-linear function of fork height."""

    breakpoint_m: float = NonNegFloat
    slopes: tuple[float, float]

    @field_validator("slopes")
    @classmethod
    def _slopes(cls, v: tuple[float, float]) -> tuple[float, float]:
        if any(s < 0.0 or s > 1.0 for s in v):
            raise ValueError("each slope must lie in [0, 1] (the inner mast never outruns the fork)")
        if v[0] == v[1] == 0.0:
            raise ValueError("at least one slope must be > 0")
        return v


class CameraMountConfig(ConfigModel):
    xyz_m: tuple[float, float, float]
    pitch_down_deg: float = Field(ge=0.0, le=90.0)
    roll_deg: float = Field(default=0.0, ge=-45.0, le=45.0)
    yaw_deg: float = Field(default=0.0, ge=-45.0, le=45.0)


class TineConfig(ConfigModel):
    length_m: float = PosFloat
    width_m: float = PosFloat
    thickness_m: float = PosFloat
    spacing_m: float = PosFloat

    @model_validator(mode="after")
    def _no_overlap(self) -> "TineConfig":
        if self.spacing_m <= self.width_m:
            raise ValueError("spacing_m: must exceed width_m (the two tines would overlap)")
        return self


class TruckConfig(ConfigModel):
    reach_base_x_m: float
    reach_range_m: Range
    fork_height_range_m: Range
    tilt_range_deg: Range
    heel_x_m: float
    tilt_axis_from_heel_m: tuple[float, float]
    mast: MastConfig
    camera_mount: CameraMountConfig
    tines: TineConfig

    @field_validator("reach_range_m", "fork_height_range_m", "tilt_range_deg")
    @classmethod
    def _ranges(cls, v: Range) -> Range:
        return ordered(v)

    @field_validator("tilt_range_deg")
    @classmethod
    def _tilt_sane(cls, v: Range) -> Range:
        if v[0] < -30.0 or v[1] > 30.0:
            raise ValueError("fork tilt beyond +-30 deg is not a forklift")
        return v

    @property
    def tilt_range(self) -> Range:
        """Tilt range in radians."""
        return (math.radians(self.tilt_range_deg[0]), math.radians(self.tilt_range_deg[1]))


class CameraConfig(ConfigModel):
    width_px: int = Field(gt=0)
    height_px: int = Field(gt=0)
    hfov_deg: float = Field(gt=0.0, lt=180.0)
    vfov_deg: float = Field(gt=0.0, lt=180.0)
    depth_range_m: SensorRange
    rate_hz: float = Field(gt=0.0, le=30.0)
    #: a calibrated camera's focal lengths [fx, fy] in pixels (null: from hfov_deg/vfov_deg)
    focal_px: tuple[float, float] | None = None
    #: its principal point [cx, cy] in pixels, 0 at the first pixel's centre (null: centred)
    principal_point_px: tuple[float, float] | None = None

    @field_validator("focal_px")
    @classmethod
    def _focal(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not all(math.isfinite(f) and f > 0.0 for f in v):
            raise ValueError(f"must be two finite focal lengths > 0 px, not {list(v)}")
        return v

    @model_validator(mode="after")
    def _principal_inside(self) -> "CameraConfig":
        c = self.principal_point_px
        if c is not None and not (0.0 <= c[0] <= self.width_px - 1 and 0.0 <= c[1] <= self.height_px - 1):
            raise ValueError(
                f"principal_point_px: {list(c)} lies outside the {self.width_px}x{self.height_px} image"
            )
        return self


class PalletConfig(ConfigModel):
    length_m: float = PosFloat
    width_m: float = PosFloat
    height_m: float = PosFloat
    deck_thickness_m: float = PosFloat
    fork_opening_m: float = PosFloat
    mass_kg: float = PosFloat
    heel_gap_m: float = NonNegFloat

    @model_validator(mode="after")
    def _stack(self) -> "PalletConfig":
        stack = 2 * self.deck_thickness_m + self.fork_opening_m
        if abs(stack - self.height_m) > 1e-3:
            raise ValueError(
                f"height_m: {self.height_m} must equal two decks plus the fork opening ({stack:.4f})"
            )
        return self


class TrackerConfig(ConfigModel):
    num_points: int = Field(gt=0)
    min_points: int = Field(gt=0)
    seed: int = 0
    crop_above_top_m: float = PosFloat
    crop_below_top_m: float = NonNegFloat
    crop_margin_m: float = NonNegFloat
    num_threads: int = Field(ge=1, le=64)
    num_measured_points: int = Field(gt=0)
    track_margin_m: float = NonNegFloat
    denoise_jump_m: float = NonNegFloat
    denoise_min_support: int = Field(ge=1, le=9)
    registration_type: Literal["GICP", "PLANE_ICP"]
    locked_dofs: tuple[Literal["roll", "pitch", "yaw", "x", "y", "z"], ...]
    coarse_max_correspondence_m: float = PosFloat
    fine_max_correspondence_m: float = PosFloat
    robust_scale_m: float = PosFloat
    coarse_num_points: int = Field(ge=0)
    max_iterations: int = Field(ge=1, le=1000)
    rotation_epsilon_deg: float = PosFloat
    translation_epsilon_m: float = PosFloat
    num_neighbors: int = Field(ge=5, le=100)
    min_fitness: float = Field(ge=0.0, le=1.0)
    max_correction_m: float = PosFloat
    max_correction_deg: float = Field(gt=0.0, le=90.0)
    warm_start: bool
    # issue 14: crop to the load's measured extent (else to crop_above_top_m), searched up to
    # crop_column_height_m above the deck, kept up to its top + load_margin_m
    adaptive_crop: bool = True
    crop_column_height_m: float = Field(default=2.5, gt=0.0)
    load_margin_m: float = Field(default=0.05, ge=0.0)
    # integrity checks (tracking.integrity); a failed check makes the estimate invalid
    integrity_checks: bool = True
    integrity_max_rmse_ratio: float = Field(default=2.5, gt=1.0)
    integrity_max_part_deg: float = Field(default=0.5, gt=0.0)
    # the load check (tracking.pallet_layer; MultiSensorTracker): the pallet's own surfaces
    # fitted apart from the load, where they pin its pitch to load_check_max_pitch_std_deg;
    # a fit of pallet and load pitched more than load_check_takeover_deg off it: the estimate
    # is that fit of the pallet's own surfaces; more than max(load_check_min_shift_deg,
    # load_check_sigmas x that fit's std) twice in a row: the load moved on the pallet, and
    # from then on a frame whose pallet surfaces cannot be fitted is invalid
    load_check: bool = True
    load_check_points: int = Field(default=3000, ge=300)
    load_check_max_pitch_std_deg: float = Field(default=0.02, gt=0.0)
    load_check_min_shift_deg: float = Field(default=0.2, gt=0.0)
    load_check_sigmas: float = Field(default=25.0, gt=0.0)
    load_check_takeover_deg: float = Field(default=0.05, gt=0.0)
    # true: a descent whose start view cannot build the load check (no sensor sees enough of
    # the pallet's own surfaces beside the load) does not start: tracking fails, naming why
    load_check_required: bool = False
    # a load measured at start higher than this above the deck (or whose top is not seen)
    # makes the check required as load_check_required does: a tall load can lean on its
    # pallet, and the fit of pallet and load then follows it, valid and degrees off. The
    # mast camera alone cannot build the check: such a start is refused with the reason.
    # null: never (tracked on the fit of pallet and load at any height)
    load_check_required_above_m: float | None = Field(default=1.0, gt=0.0)

    @model_validator(mode="after")
    def _min_le_num(self) -> "TrackerConfig":
        if self.min_points > self.num_points:
            raise ValueError("min_points: must be <= num_points")
        if self.min_points > self.num_measured_points:
            raise ValueError("min_points: must be <= num_measured_points")
        if self.fine_max_correspondence_m > self.coarse_max_correspondence_m:
            raise ValueError("fine_max_correspondence_m: must be <= coarse_max_correspondence_m")
        if self.locked_dofs and self.registration_type != "PLANE_ICP":
            raise ValueError("locked_dofs: only the PLANE_ICP solver can lock degrees of freedom; use [] with GICP")
        if len(set(self.locked_dofs)) >= 6:
            raise ValueError("locked_dofs: at least one degree of freedom must stay free")
        return self

    @property
    def rotation_epsilon(self) -> float:
        return math.radians(self.rotation_epsilon_deg)

    @property
    def max_correction(self) -> float:
        return math.radians(self.max_correction_deg)


class FastModeConfig(ConfigModel):
    """``controller.mode: fast`` (camera-rate tracking; ``palletrack.control.fast``)."""

    lower_speed_m_s: float = PosFloat  # while the pallet is carried well above the surface
    slow_clearance_m: float = PosFloat  # measured clearance below this: the paper's lowering speed
    withdraw_speed_m_s: float = PosFloat  # after the first withdraw_slow_distance_m, with fresh tracking
    withdraw_slow_distance_m: float = NonNegFloat  # withdrawn at the paper's speed first (where drag starts)
    pretilt: bool = True  # tilt the fork to the measured surface during the descent
    surface_max_age_s: float = PosFloat  # a surface measurement older than this is not used
    # near and at contact: lower_speed_m_s scaled by tracking rate / 5 Hz (the paper's mm per
    # estimate), at most this
    contact_speed_max_m_s: float = PosFloat
    # fast withdrawal: at most this far per tracking estimate (how far a starting drag can go
    # unseen), at most withdraw_speed_m_s
    withdraw_per_frame_m: float = PosFloat
    # before withdrawing: the pallet's pitch (in o) must have settled -- the mean of the second
    # half of the last settle_window_s differs from the first half's by at most this (a sprung
    # bed goes on sinking for seconds after the release)
    settle_window_s: float = PosFloat
    settle_max_change_deg: float = PosFloat


class ControllerConfig(ConfigModel):
    """Controller settings (``palletrack.control``). Cross-checks against the camera and the
    simulator (speeds, timeouts vs camera period) live in :mod:`palletrack.config.tree`."""

    tilt_threshold_deg: float = Field(gt=0.0, le=5.0)
    lower_speed_m_s: float = PosFloat
    withdraw_speed_m_s: float = PosFloat
    withdraw_kp: float = PosFloat
    clear_margin_m: float = NonNegFloat
    release_extra_descent_m: float = NonNegFloat
    max_descent_m: float = PosFloat
    stall_timeout_s: float = PosFloat
    stall_min_motion_m: float = PosFloat
    alternate_tilt_and_height: bool = False
    tilt_settle_deg: float = PosFloat
    aligned_frames_required: int = Field(ge=1)
    max_invalid_frames: int = Field(ge=1)
    # an estimate the load check must judge and cannot (TrackingEstimate.unjudged): the fork
    # stops and waits for one it can judge this long, then halts
    unjudged_timeout_s: float = PosFloat
    stale_timeout_s: float = PosFloat
    camera_timeout_s: float = PosFloat
    max_roll_deg: float = PosFloat
    witness_height_m: float = PosFloat
    witness_release_m: float = PosFloat
    witness_timeout_s: float = PosFloat
    timeout_s: float = PosFloat
    # a frame older than this on arrival is rejected; an estimate whose frame is older is not used
    max_frame_age_s: float = PosFloat
    align_timeout_s: float = PosFloat  # ALIGNING for longer than this: halt
    limit_switch_debounce_s: float = NonNegFloat  # the switch must hold a new value this long
    withdraw_distance_tolerance_m: float = NonNegFloat  # withdrawal distance bound = what the tines need + this
    # withdrawal time bound = factor * distance bound / withdraw_speed_m_s + 2 s
    withdraw_time_factor: float = Field(ge=1.0)
    odometry_stall_timeout_s: float = PosFloat  # drive commanded, odometry not advancing this long: halt
    odometry_speed_tolerance: float = PosFloat  # odometry faster than (1 + this) * commanded speed: halt
    withdraw_drag_halt_m: float = PosFloat  # tracking sees the pallet follow the fork by more than this: halt
    withdraw_odometry_disagreement_m: float = PosFloat  # pallet's apparent motion vs odometry: halt beyond this
    # how far the truck's odometry may drift, as a fraction of the travel: both limits above grow
    # by this times the distance withdrawn (a slower creep of the pallet is not told from drift)
    withdraw_odometry_drift: float = Field(ge=0.0, le=0.1)
    state_history_s: float = PosFloat  # truck states kept to interpolate the state at a frame's stamp
    # reach and fork height at a frame's stamp: a least-squares line through the readings this
    # close to it (0: interpolated between the two around it; control.history)
    state_smoothing_s: float = NonNegFloat
    # the fork stands still this long before the start frame (every estimate is measured
    # against it): its reach, fork height and tilt are lines through these readings (0: the
    # descent starts at once, the start frame's state as any frame's)
    start_settle_s: float = NonNegFloat
    mode: Literal["paper", "fast"] = "paper"
    fast: FastModeConfig


    @property
    def tilt_threshold(self) -> float:
        return math.radians(self.tilt_threshold_deg)

    @property
    def max_roll(self) -> float:
        return math.radians(self.max_roll_deg)

    @property
    def tilt_settle(self) -> float:
        return math.radians(self.tilt_settle_deg)


# --- deployment: the truck link and the live camera (palletrack.deploy, docs/deploy.md) ---
class LinkConfig(ConfigModel):
    """The two processes of a deployment: the truck's command watchdog and where the depth
    camera is published (zenoh, rmw_zenoh's key layout)."""

    command_timeout_s: float = Field(gt=0.0, le=5.0)  # truck: no valid command this long -> stop, hold tilt
    zenoh_port: int = Field(ge=1, le=65535)  # camera's zenoh TCP port on the truck's host
    domain_id: int = Field(ge=0, le=232)  # ROS domain id in the key expressions
    image_topic: str = Field(pattern=r"^/[A-Za-z0-9_/]*[A-Za-z0-9_]$")
    info_topic: str = Field(pattern=r"^/[A-Za-z0-9_/]*[A-Za-z0-9_]$")
