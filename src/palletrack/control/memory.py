"""What the controller remembers between steps, and what it reports of each step."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..kinematics import ForkState
from ..tracking.estimate import TrackingEstimate
from ..tracking.surface import SurfaceEstimate
from .command import Phase
from .withdrawal import WithdrawalMonitor

__all__ = ["StepInfo", "Memory"]


@dataclass
class StepInfo:
    """What the controller did in its last step, for logs and plots."""

    t: float
    phase: Phase
    estimates: list[TrackingEstimate] = field(default_factory=list)  # results that arrived this step
    estimate_stamps: list[float] = field(default_factory=list)  # their frames' stamps
    tilt_reference: float = float("nan")
    line_height_error: float = float("nan")  # withdrawal: target height - measured (m)
    withdrawn: float = 0.0  # withdrawal: odometry travel since it started (m)
    event: str | None = None

    @property
    def estimate(self) -> TrackingEstimate | None:
        """The newest estimate that arrived this step, if any."""
        return self.estimates[-1] if self.estimates else None


@dataclass
class Memory:
    t0: float | None = None
    now: float | None = None
    last_state: ForkState | None = None  # newest accepted, switch debounced
    last_frame_rx: float = -math.inf  # receive time of the newest accepted frame
    last_rejection: str | None = None
    rejections: dict[str, int] = field(default_factory=dict)
    start_height: float | None = None
    tilt_reference: float | None = None
    invalid_frames: int = 0
    unjudged_since: float | None = None  # waiting for the load check to judge since (controller time)
    unjudged_reason: str | None = None  # the last unjudged estimate's reason
    load_moved: bool = False  # an estimate of the pallet's own surfaces came (the load moved on it)
    estimate: TrackingEstimate | None = None  # newest valid estimate
    estimate_stamp: float = -math.inf  # its frame's stamp
    estimate_state: ForkState | None = None  # the fork state at that frame
    start_submitted: bool = False
    lowering_from: float | None = None  # when the descent began (the fork stood still before)
    tracking: bool = False
    release_height: float | None = None
    align_since: float | None = None
    aligned: list[float] = field(default_factory=list)  # fork heights of consecutive aligned frames
    aligned_poses: list[tuple[np.ndarray, float]] = field(default_factory=list)  # their (T_o_pallet, odometry), reach noise out
    stall_ref: tuple[float, float] | None = None  # (t, height) when the stall window began
    witness_since: float | None = None
    withdrawal: WithdrawalMonitor | None = None
    withdraw_ok_stamp: float = -math.inf  # frame stamp of the newest estimate that passed the withdrawal check
    touched: bool = False  # fast mode: the pallet has met the surface (switch or tracker)
    surface: SurfaceEstimate | None = None  # fast mode: newest valid landing-surface measurement
    surface_stamp: float = -math.inf
    surface_height: float = math.nan  # fork height at that frame
    pallet_pitch: list[tuple[float, float]] = field(default_factory=list)  # fast mode: (frame stamp, pallet pitch change) while ALIGNING
    rate_hz: float = 0.0  # tracking rate: smoothed 1 / interval between valid estimates' frames
    rate_stamp: float = -math.inf
    events: list[tuple[float, str]] = field(default_factory=list)
