"""The feasibility rule, stated before any run: can this surface be unloaded at all?

The fork must lie parallel to the surface before it withdraws. The chassis stands level on
the ground, so the tilt that makes the tines parallel to the surface is the surface's pitch
in the chassis frame: ``-angle`` for a surface that rises away from the truck ("up"),
``+angle`` for one that falls away ("down"), with ``angle`` the surface's inclination once
our pallet rests on it (``sim.floor.angle_deg``; for a truck bed
``sim.bed.angle_with_pallet_deg``, the angle it sinks to under our pallet).

A run is **infeasible** when that tilt lies outside ``truck.tilt_range_deg`` by more than
the parallelism the controller asks for (``controller.tilt_threshold_deg``, the paper's
0.25 deg): the fork cannot become parallel, so it cannot withdraw without dragging the
pallet. (Within that margin the fork at its end stop is parallel enough: the sweep's runs
needing 6.01 and 6.14 deg of a 6 deg range completed without drag.) There the right
outcome is a halt whose reason says so (how much tilt was needed), never a drag. The rule
uses the nominal geometry only: calibration faults and sensor noise do not change it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Feasibility", "feasibility", "surface_angle_deg"]


@dataclass(frozen=True)
class Feasibility:
    feasible: bool
    required_tilt_deg: float  # fork tilt that lies parallel to the surface (positive lowers the tips)
    reason: str | None  # why not, when infeasible


def surface_angle_deg(cfg) -> float:
    """Inclination of the target surface with our pallet on it (>= 0, degrees)."""
    s = cfg.sim
    return float(s.floor.angle_deg if s.surface.kind == "floor" else s.bed.angle_with_pallet_deg)


def feasibility(cfg) -> Feasibility:
    angle = surface_angle_deg(cfg)
    required = -angle if cfg.sim.surface.direction == "up" else angle
    lo, hi = cfg.truck.tilt_range_deg
    tol = cfg.controller.tilt_threshold_deg
    if lo - tol <= required <= hi + tol:
        return Feasibility(True, required, None)
    return Feasibility(
        False,
        required,
        f"surface needs fork tilt {required:+.2f} deg, outside truck.tilt_range_deg [{lo:g}, {hi:g}] "
        f"by more than controller.tilt_threshold_deg ({tol:g})",
    )
