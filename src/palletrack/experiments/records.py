"""Per-run records of closed-loop experiments and how their outcome is decided (no simulator imports)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from ..control.results import WAIT_END, WAIT_START

__all__ = ["DRAG_LIMIT_M", "OUTCOMES", "PHASES", "RunRecord", "classify", "phase_times", "load_check_wait"]

#: The phases an unload time is broken into (``RunRecord.phase_s``).
PHASES = ("lowering", "aligning", "withdrawing")

#: The pallet moved more than this on the surface during withdrawal: it was dragged.
DRAG_LIMIT_M = 0.005


@dataclass
class RunRecord:
    """One run's results; ``to_json()`` has the stable keys of ``results.json``."""

    scenario: str
    controller: str  # "proposed" | "none"
    outcome: str  # one of OUTCOMES, decided by classify() from the truth
    halt_reason: str | None  # the controller's own, when it halted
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
    outcome_reason: str | None = None  # why the outcome is not "completed"
    final_tip_clearance_m: float | None = None  # true: > 0 when the tips are out of the pallet
    truck_travel_m: float = 0.0  # true chassis travel during withdrawal
    camera_backend: str | None = None  # "renderer" | "raycast"
    camera_fallback_reason: str | None = None  # why "auto" ray cast instead of rendering
    withdraw_distance_bound_m: float | None = None  # the controller's bound on withdrawal travel
    phase_s: dict[str, float] = field(default_factory=dict)  # seconds in each of PHASES
    controller_mode: str = "paper"  # controller.mode
    # the load check (several sensors): estimates it judged, and the largest |load shift| (deg)
    load_check_judged: int = 0
    max_load_shift_deg: float | None = None
    # valid estimates that are a fit of the pallet's own surfaces (the load moved on it)
    pallet_surface_estimates: int = 0
    # the worst |relative tilt error| of a valid estimate, against the truth at its frame's time (deg)
    max_tilt_error_deg: float | None = None
    # seconds the fork stood still waiting for the load check to judge (load_check_wait)
    load_check_wait_s: float = 0.0

    def to_json(self) -> dict:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        d["events"] = [{"t": round(t, 3), "event": e} for t, e in self.events]
        return d


OUTCOMES = ("completed", "halted", "dragged", "timeout", "unsafe")


def phase_times(events, t_end: float) -> dict[str, float]:
    """Seconds spent in each of :data:`PHASES`, from the controller's ``(t, event)`` log
    (phase changes are events named after the phase), up to DONE, a halt or ``t_end``."""
    marks = [(t, e) for t, e in events if e in PHASES or e == "done" or e.startswith("halted")]
    out = {p: 0.0 for p in PHASES}
    for (t0, e0), (t1, _) in zip(marks, marks[1:] + [(t_end, "end")]):
        if e0 in out:
            out[e0] += round(t1 - t0, 6)
    return out


def load_check_wait(events, t_end: float) -> float:
    """Seconds the fork stood still waiting for the load check, from the controller's
    ``(t, event)`` log: each wait ends when the check judges again, at a halt or ``t_end``."""
    total, since = 0.0, None
    for t, e in events:
        if e.startswith(WAIT_START) and since is None:
            since = t
        elif since is not None and (e.startswith(WAIT_END) or e.startswith("halted")):
            total, since = total + (t - since), None
    if since is not None:
        total += t_end - since
    return round(total, 3)


def classify(
    end_reason: str,
    final_phase: str,
    drag_m: float | None,
    final_tip_clearance_m: float,
    halt_reason: str | None = None,
) -> tuple[str, str | None]:
    """The run's outcome and why, decided from the simulator's truth, not the controller's claim.

    - ``dragged``: the pallet moved more than :data:`DRAG_LIMIT_M` on the surface during
      withdrawal (``drag_m``; None: there was no withdrawal), whatever the controller said
      (a dragged pallet often still has the tines in it: the paper's Case 4);
    - ``unsafe``: the controller said DONE with the tines still in the pallet (true tip
      clearance <= 0 at the end of the run);
    - ``timeout``: the run hit its time limit (``end_reason == "timeout"``) before the
      controller finished or halted;
    - ``halted``: the controller stopped itself (``halt_reason`` says why);
    - ``completed``: DONE, the true tips out of the pallet, drag within the limit.
    """
    drag = drag_m or 0.0
    if drag > DRAG_LIMIT_M:
        return "dragged", (
            f"the pallet moved {drag * 1000:.1f} mm on the surface during withdrawal "
            f"(limit {DRAG_LIMIT_M * 1000:g} mm)"
        )
    if final_phase == "done" and final_tip_clearance_m <= 0.0:
        return "unsafe", (
            f"the controller reported done with the tines still {max(0.0, -final_tip_clearance_m) * 1000:.0f} mm "
            "inside the pallet (true tip clearance)"
        )
    if end_reason == "timeout":
        return "timeout", f"the run's time limit was reached in phase {final_phase}"
    if final_phase == "done":
        return "completed", None
    return "halted", halt_reason
