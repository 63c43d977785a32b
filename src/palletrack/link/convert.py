"""Between link messages and the core's types (:class:`~palletrack.kinematics.ForkState`,
:class:`palletrack.control.ForkCommand`)."""

from __future__ import annotations

from palletrack import control
from palletrack.kinematics import ForkState

from .messages import ForkCommand, LinkPhase, TruckState, TruckStatus

__all__ = ["to_fork_state", "from_fork_state", "from_command", "to_link_phase", "to_control_phase"]

_STOP_PHASES = (control.Phase.HALTED, control.Phase.DONE)


def to_link_phase(phase: control.Phase) -> LinkPhase:
    return LinkPhase[phase.name]


def to_control_phase(phase: LinkPhase) -> control.Phase:
    return control.Phase[phase.name]


def to_fork_state(msg: TruckState, receive_stamp: float) -> ForkState:
    """The controller's view of a received state: ``stamp`` is ``receive_stamp`` (the
    controller's monotonic clock, s), ``truck_stamp`` the sender time in s."""
    return ForkState(
        reach=msg.reach,
        fork_height=msg.fork_height,
        tilt=msg.tilt,
        limit_switch=msg.limit_switch,
        odometry=msg.odometry,
        stamp=receive_stamp,
        truck_stamp=msg.sender_ns * 1e-9,
    )


def from_fork_state(state: ForkState, seq: int, sender_ns: int, status: TruckStatus = TruckStatus(0)) -> TruckState:
    """The truck's message for a measured state (its ``stamp`` fields are not sent: the
    header's ``sender_ns`` is the measurement time)."""
    return TruckState(
        seq=seq,
        sender_ns=sender_ns,
        reach=state.reach,
        fork_height=state.fork_height,
        tilt=state.tilt,
        odometry=state.odometry,
        limit_switch=bool(state.limit_switch),
        status=status,
    )


def from_command(cmd: control.ForkCommand, seq: int, sender_ns: int, stop: bool = False) -> ForkCommand:
    """The wire command for a controller command. A HALTED or DONE command, or ``stop``,
    gives ``stop=True`` with zero lift and drive velocity (the tilt reference is sent as it
    is; the truck holds its tilt anyway)."""
    stop = stop or cmd.phase in _STOP_PHASES
    return ForkCommand(
        seq=seq,
        sender_ns=sender_ns,
        lift_velocity=0.0 if stop else cmd.lift_velocity,
        tilt_reference=cmd.tilt_reference,
        drive_velocity=0.0 if stop else cmd.drive_velocity,
        phase=to_link_phase(cmd.phase),
        stop=stop,
    )
