"""Per-run records and traces of closed-loop experiments (no simulator imports)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["DRAG_LIMIT_M", "Trace", "RunRecord", "drag_during", "classify"]

#: The pallet moved more than this on the surface during withdrawal: it was dragged.
DRAG_LIMIT_M = 0.005


@dataclass
class Trace:
    """Time series of one run, one row per controller step (SI units, radians).

    ``est_*`` are NaN on steps without a new valid estimate; ``pallet_surface_xy`` is the true
    in-plane displacement of the pallet on the target surface since touchdown (N, 2), in the
    surface's frame (not the truck's moving frame o).
    """

    t: np.ndarray
    phase: list[str]
    fork_height: np.ndarray
    tilt: np.ndarray
    tilt_reference: np.ndarray
    limit_switch: np.ndarray
    lift_command: np.ndarray
    drive_command: np.ndarray
    est_relative_tilt: np.ndarray
    est_height_offset: np.ndarray
    est_valid: np.ndarray  # 1 valid, 0 invalid, NaN no update this step
    est_elapsed: np.ndarray
    true_relative_tilt: np.ndarray
    true_fork_tilt: np.ndarray
    pallet_surface_xy: np.ndarray  # (N, 2)
    pallet_displacement: np.ndarray  # on the surface since touchdown (m)
    surface_pitch: np.ndarray

    def phase_start(self, name: str) -> float | None:
        for ti, ph in zip(self.t, self.phase):
            if ph == name:
                return float(ti)
        return None


@dataclass
class RunRecord:
    """One run's results; ``to_json()`` has the stable keys of ``results.json``."""

    scenario: str
    controller: str  # "proposed" | "none"
    outcome: str  # "completed" | "halted" | "dragged"
    halt_reason: str | None
    drag_mm: float
    final_fork_tilt_deg: float
    final_true_relative_tilt_deg: float
    final_estimated_relative_tilt_deg: float | None
    tilt_error_rms_deg: float | None
    tracking_rate_hz: float
    unload_time_s: float | None
    seed: int
    final_phase: str = ""
    surface_final_deg: float = float("nan")
    tracker_latency_median_ms: float | None = None
    invalid_estimates: int = 0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    events: list[tuple[float, str]] = field(default_factory=list)

    def to_json(self) -> dict:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        d["events"] = [{"t": round(t, 3), "event": e} for t, e in self.events]
        return d


def drag_during(trace: Trace, t_start: float | None) -> float:
    """Largest true pallet displacement (m) on the surface since ``t_start``."""
    if t_start is None:
        return 0.0
    sel = trace.t >= t_start
    if not np.any(sel):
        return 0.0
    p = trace.pallet_surface_xy[sel]
    return float(np.max(np.linalg.norm(p - p[0], axis=1)))


def classify(final_phase: str, drag_m: float) -> str:
    """The run's outcome from the controller's final phase and the withdrawal drag."""
    if drag_m > DRAG_LIMIT_M:
        return "dragged"
    if final_phase == "done":
        return "completed"
    return "halted"
