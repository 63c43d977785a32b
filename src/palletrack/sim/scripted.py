"""A scripted controller: a fixed sequence of commands (tests, benchmarks, demos)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control import ForkCommand, Phase
from ..kinematics import ForkState
from ..tracking import Frame

__all__ = ["Segment", "ScriptedController"]


@dataclass(frozen=True)
class Segment:
    """Hold these set points for ``duration_s`` (SI units, radians)."""

    duration_s: float
    lift_velocity: float = 0.0
    tilt_reference: float = 0.0
    drive_velocity: float = 0.0
    phase: Phase = Phase.LOWERING


class ScriptedController:
    """Plays ``segments`` one after the other, then reports DONE (holding the last tilt).

    It ignores its sensors -- it is a stand-in for a controller, not one.
    """

    def __init__(self, segments: list[Segment]):
        if not segments:
            raise ValueError("ScriptedController needs at least one segment")
        self.segments = list(segments)
        self._ends = np.cumsum([s.duration_s for s in self.segments])

    def step(self, t: float, state: ForkState | None, frame: Frame | None) -> ForkCommand:
        i = int(np.searchsorted(self._ends, t + 1e-9, side="right"))
        if i >= len(self.segments):
            return ForkCommand.hold(self.segments[-1].tilt_reference, Phase.DONE)
        s = self.segments[i]
        return ForkCommand(lift_velocity=s.lift_velocity, tilt_reference=s.tilt_reference,
                           drive_velocity=s.drive_velocity, phase=s.phase)
