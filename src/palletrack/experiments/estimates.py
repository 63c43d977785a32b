"""The controller's estimates over an episode, row by row beside the episode's log.

The simulator's :class:`~palletrack.sim.EpisodeLog` knows the truth, the sensors and the
commands; what the tracker estimated is the controller's. :class:`EstimateRecorder` is a
:class:`~palletrack.sim.Recorder` that keeps it, one row per row of the log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

__all__ = ["EstimateLog", "EstimateRecorder"]


@dataclass
class EstimateLog:
    """One row per episode row (SI units, radians): NaN where no new estimate was made.

    ``valid``: 1 valid, 0 invalid, NaN no update that step; ``elapsed_s``: the tracker's
    compute time for the estimate; ``sensors`` / ``missing``: whose frames went into that
    row's estimate and which sensors sent none (``()`` / None: no estimate, or the single
    camera); ``load_shift``: the estimate's pitch off the pallet's own surfaces where the
    load check judged it (NaN elsewhere; ``TrackingEstimate.load_shift``); ``frame_stamp``:
    the estimate's frame's capture time (controller clock, the simulator's time; NaN: no
    estimate); ``surfaces``: what it is a fit of (``TrackingEstimate.surfaces``; "" for none).
    """

    t: np.ndarray
    relative_tilt: np.ndarray
    height_offset: np.ndarray
    valid: np.ndarray
    elapsed_s: np.ndarray
    sensors: list[tuple[str, ...]] = field(default_factory=list)
    missing: list[str | None] = field(default_factory=list)
    load_shift: np.ndarray = field(default_factory=lambda: np.empty(0))
    frame_stamp: np.ndarray = field(default_factory=lambda: np.empty(0))
    surfaces: list[str] = field(default_factory=list)

    @property
    def ok(self) -> np.ndarray:
        """Rows with a new valid estimate."""
        return self.valid == 1


class EstimateRecorder:
    """Keeps the estimate the controller made at each step (``controller.last_info``).

    ``on_progress(t, t_max)`` is called every 25 steps and at the end (a progress bar).
    """

    def __init__(self, controller, on_progress: Callable[[float, float], None] | None = None, t_max: float = 0.0):
        self.ctl = controller
        self.on_progress = on_progress
        self.t_max = t_max
        self.rows: list[tuple[float, float, float, float, float, float, float]] = []
        self.sources: list[tuple[tuple[str, ...], str | None, str]] = []

    def on_reset(self, env, obs) -> None:
        self.rows.clear()
        self.sources.clear()

    def on_step(self, obs, cmd) -> None:
        info = self.ctl.last_info
        # during the episode's tail the controller is not stepped: no new estimate then
        e = info.estimate if info is not None and info.t == obs.t else None
        stamp = info.estimate_stamps[-1] if e is not None and info.estimate_stamps else math.nan
        if e is None:
            self.rows.append((obs.t, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan))
        elif e.valid:
            self.rows.append((obs.t, e.relative_tilt, e.height_offset, 1.0, e.elapsed_s, e.load_shift, stamp))
        else:
            self.rows.append((obs.t, math.nan, math.nan, 0.0, e.elapsed_s, e.load_shift, stamp))
        self.sources.append(((), None, "") if e is None else (tuple(e.sensors), e.missing, e.surfaces))
        if self.on_progress is not None and len(self.rows) % 25 == 0:
            self.on_progress(obs.t, self.t_max)

    def on_end(self, log) -> None:
        if self.on_progress is not None:
            self.on_progress(log.duration_s, log.duration_s)  # the run ended here

    def estimates(self) -> EstimateLog:
        a = np.array(self.rows, dtype=np.float64).reshape(-1, 7)
        return EstimateLog(t=a[:, 0], relative_tilt=a[:, 1], height_offset=a[:, 2], valid=a[:, 3], elapsed_s=a[:, 4],
                           load_shift=a[:, 5], sensors=[s for s, _, _ in self.sources], missing=[m for _, m, _ in self.sources],
                           frame_stamp=a[:, 6], surfaces=[f for _, _, f in self.sources])
