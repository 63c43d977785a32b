"""Per-run records of closed-loop experiments and how their outcome is decided (no simulator imports)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

__all__ = ["DRAG_LIMIT_M", "RunRecord", "classify"]

#: The pallet moved more than this on the surface during withdrawal: it was dragged.
DRAG_LIMIT_M = 0.005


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
    camera_backend: str | None = None  # "renderer" | "raycast"
    camera_fallback_reason: str | None = None  # why "auto" ray cast instead of rendering

    def to_json(self) -> dict:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        d["events"] = [{"t": round(t, 3), "event": e} for t, e in self.events]
        return d


def classify(final_phase: str, drag_m: float) -> str:
    """The run's outcome from the controller's final phase and the withdrawal drag."""
    if drag_m > DRAG_LIMIT_M:
        return "dragged"
    if final_phase == "done":
        return "completed"
    return "halted"
