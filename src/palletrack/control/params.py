"""Controller settings in SI units and radians (``controller:`` in the config)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["ControllerParams"]


@dataclass(frozen=True)
class ControllerParams:
    """See ``docs/controller.md`` and the ``controller:`` section of the default config."""

    tilt_threshold: float = math.radians(0.25)
    lower_speed: float = 0.05
    withdraw_speed: float = 0.10
    withdraw_kp: float = 2.0
    clear_margin: float = 0.10
    release_extra_descent: float = 0.015
    max_descent: float = 0.40
    stall_timeout: float = 3.0
    stall_min_motion: float = 0.003
    alternate_tilt_and_height: bool = False
    tilt_settle: float = math.radians(0.1)
    aligned_frames: int = 2
    max_invalid_frames: int = 5
    unjudged_timeout: float = 5.0
    stale_timeout: float = 0.5
    camera_timeout: float = 1.0
    max_roll: float = math.radians(2.0)
    witness_height: float = 0.03
    witness_release: float = 0.003
    witness_timeout: float = 1.5
    timeout: float = 120.0
    # inputs and time
    max_frame_age: float = 0.5
    state_history: float = 1.0
    state_smoothing: float = 0.0
    start_settle: float = 0.0
    switch_debounce: float = 0.1
    # phases
    align_timeout: float = 15.0
    withdraw_distance_tolerance: float = 0.05
    withdraw_time_factor: float = 1.5
    odometry_stall_timeout: float = 0.6
    odometry_speed_tolerance: float = 0.5
    withdraw_drag_halt: float = 0.004
    withdraw_odometry_disagreement: float = 0.03
    withdraw_odometry_drift: float = 0.005
    # mode "fast" (camera-rate tracking): see palletrack.control.fast
    mode: str = "paper"
    fast_lower_speed: float = 0.15
    fast_slow_clearance: float = 0.08
    fast_withdraw_speed: float = 0.30
    fast_withdraw_slow_distance: float = 0.05
    fast_pretilt: bool = True
    surface_max_age: float = 0.3
    fast_contact_speed_max: float = 0.05
    fast_withdraw_per_frame: float = 0.015
    fast_settle_window: float = 0.6
    fast_settle_max_change: float = math.radians(0.02)

    def __post_init__(self):
        if self.mode not in ("paper", "fast"):
            raise ValueError(f"mode must be 'paper' or 'fast', got {self.mode!r}")
        if not 0.0 <= self.start_settle <= self.state_history:
            raise ValueError(f"start_settle_s ({self.start_settle}) must lie in [0, state_history_s ({self.state_history})]: "
                             "the history keeps the readings it averages")

    @classmethod
    def from_config(cls, c) -> "ControllerParams":
        return cls(
            tilt_threshold=c.tilt_threshold,
            lower_speed=c.lower_speed_m_s,
            withdraw_speed=c.withdraw_speed_m_s,
            withdraw_kp=c.withdraw_kp,
            clear_margin=c.clear_margin_m,
            release_extra_descent=c.release_extra_descent_m,
            max_descent=c.max_descent_m,
            stall_timeout=c.stall_timeout_s,
            stall_min_motion=c.stall_min_motion_m,
            alternate_tilt_and_height=c.alternate_tilt_and_height,
            tilt_settle=c.tilt_settle,
            aligned_frames=c.aligned_frames_required,
            max_invalid_frames=c.max_invalid_frames,
            unjudged_timeout=c.unjudged_timeout_s,
            stale_timeout=c.stale_timeout_s,
            camera_timeout=c.camera_timeout_s,
            max_roll=c.max_roll,
            witness_height=c.witness_height_m,
            witness_release=c.witness_release_m,
            witness_timeout=c.witness_timeout_s,
            timeout=c.timeout_s,
            max_frame_age=c.max_frame_age_s,
            state_history=c.state_history_s,
            state_smoothing=c.state_smoothing_s,
            start_settle=c.start_settle_s,
            switch_debounce=c.limit_switch_debounce_s,
            align_timeout=c.align_timeout_s,
            withdraw_distance_tolerance=c.withdraw_distance_tolerance_m,
            withdraw_time_factor=c.withdraw_time_factor,
            odometry_stall_timeout=c.odometry_stall_timeout_s,
            odometry_speed_tolerance=c.odometry_speed_tolerance,
            withdraw_drag_halt=c.withdraw_drag_halt_m,
            withdraw_odometry_disagreement=c.withdraw_odometry_disagreement_m,
            withdraw_odometry_drift=c.withdraw_odometry_drift,
            mode=c.mode,
            fast_lower_speed=c.fast.lower_speed_m_s,
            fast_slow_clearance=c.fast.slow_clearance_m,
            fast_withdraw_speed=c.fast.withdraw_speed_m_s,
            fast_withdraw_slow_distance=c.fast.withdraw_slow_distance_m,
            fast_pretilt=c.fast.pretilt,
            surface_max_age=c.fast.surface_max_age_s,
            fast_contact_speed_max=c.fast.contact_speed_max_m_s,
            fast_withdraw_per_frame=c.fast.withdraw_per_frame_m,
            fast_settle_window=c.fast.settle_window_s,
            fast_settle_max_change=math.radians(c.fast.settle_max_change_deg),
        )
