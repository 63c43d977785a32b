"""What a controller asks of the truck, every step."""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = ["Phase", "ForkCommand"]


class Phase(enum.Enum):
    IDLE = "idle"
    LOWERING = "lowering"
    ALIGNING = "aligning"  # limit switch off, fork not yet parallel to the pallet
    WITHDRAWING = "withdrawing"
    DONE = "done"
    HALTED = "halted"


@dataclass(frozen=True, kw_only=True)
class ForkCommand:
    """Set points for one control step (SI units, radians).

    - ``lift_velocity``: fork lift speed (m/s, positive up);
    - ``tilt_reference``: fork tilt set point (rad, positive lowers the tips);
    - ``drive_velocity``: chassis speed along x of o (m/s, negative reverses);
    - ``phase`` and, when halted, ``halt_reason``.
    A halted or finished controller commands zero lift and drive velocity and holds the tilt.
    """

    lift_velocity: float
    tilt_reference: float
    drive_velocity: float
    phase: Phase
    halt_reason: str | None = None

    @classmethod
    def hold(cls, tilt: float, phase: Phase, halt_reason: str | None = None) -> "ForkCommand":
        """Zero motion, tilt held where it is."""
        return cls(lift_velocity=0.0, tilt_reference=tilt, drive_velocity=0.0, phase=phase, halt_reason=halt_reason)
