"""Actuator shaping: a :class:`~palletrack.control.ForkCommand` becomes servo set points.

- ``lift_velocity`` is integrated into the lift servo's position reference (clipped to
  ``sim.lift.max_speed_m_s`` and the fork-height range; below ``sim.lift.deadband_m_s``
  it does nothing). The servo reaches it through a first-order lag and can only pull: a
  fork resting on something stays there while the reference runs on below it (a slack
  chain), and must be taken up again before the fork rises.
- ``tilt_reference`` goes to the tilt servo through a rate limit (``sim.tilt.max_rate_deg_s``),
  a deadband (changes below ``sim.tilt.deadband_deg`` are ignored) and a lag.
- ``drive_velocity`` is the chassis velocity servo's set point; the reach stays put.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import SimConfig
from ..control import ForkCommand
from ..kinematics import ForkState, TruckGeometry

__all__ = ["ServoReferences", "CommandShaper"]


@dataclass(frozen=True)
class ServoReferences:
    """Set points of the four servos: chassis velocity (m/s), reach (m), fork-height
    reference (m), tilt reference (rad)."""

    drive: float
    reach: float
    lift: float
    tilt: float


class CommandShaper:
    """Turns one command per control period into servo references, with the hydraulics'
    limits (see the module docstring)."""

    def __init__(self, sim: SimConfig, geometry: TruckGeometry, period_s: float):
        self.sim = sim
        self.period = period_s
        self.fork_height_range = geometry.fork_height_range
        self.tilt_range = geometry.tilt_range

    def reset(self, state0: ForkState) -> ServoReferences:
        self.lift_ref = state0.fork_height
        self.tilt_ref = state0.tilt
        self.reach_ref = state0.reach
        self.drive = 0.0
        return self.references()

    def references(self) -> ServoReferences:
        return ServoReferences(drive=self.drive, reach=self.reach_ref, lift=self.lift_ref, tilt=self.tilt_ref)

    def take(self, cmd: ForkCommand) -> ServoReferences:
        """Apply ``cmd`` for one control period; raises ``ValueError`` on a non-finite command."""
        s = self.sim
        values = (cmd.lift_velocity, cmd.tilt_reference, cmd.drive_velocity)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"non-finite command {cmd}")
        v = float(np.clip(cmd.lift_velocity, -s.lift.max_speed_m_s, s.lift.max_speed_m_s))
        if abs(v) < s.lift.deadband_m_s:
            v = 0.0
        lo, hi = self.fork_height_range
        self.lift_ref = float(np.clip(self.lift_ref + v * self.period, lo, hi))
        lo, hi = self.tilt_range
        err = float(np.clip(cmd.tilt_reference, lo, hi)) - self.tilt_ref
        if abs(err) >= math.radians(s.tilt.deadband_deg):
            step = math.radians(s.tilt.max_rate_deg_s) * self.period
            self.tilt_ref += float(np.clip(err, -step, step))
        self.drive = float(np.clip(cmd.drive_velocity, -s.drive.max_speed_m_s, s.drive.max_speed_m_s))
        return self.references()
