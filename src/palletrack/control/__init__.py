"""Unloading control (pure core): the controller, its inputs, tracking off the loop.

``make_controller(cfg, kind)`` builds an :class:`UnloadController` (or the baseline
:class:`NoTiltControl`); ``step(now, state, frame) -> ForkCommand``.
"""

from .command import ForkCommand, Phase
from .controller import NoTiltControl, StepInfo, UnloadController, make_controller
from .history import StateHistory
from .params import ControllerParams
from .tracking_runner import ScheduledRunner, ThreadedRunner, TrackingJob, TrackingResult, TrackingRunner

__all__ = [
    "ForkCommand",
    "Phase",
    "ControllerParams",
    "UnloadController",
    "NoTiltControl",
    "StepInfo",
    "make_controller",
    "StateHistory",
    "TrackingJob",
    "TrackingResult",
    "TrackingRunner",
    "ScheduledRunner",
    "ThreadedRunner",
]
