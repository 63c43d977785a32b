"""Fast mode (``controller.mode: fast``): what camera-rate tracking makes possible.

- While the pallet is carried, each frame also measures the landing surface
  (:func:`~palletrack.tracking.surface.estimate_surface`); with a fresh measurement saying the
  pallet is well clear of it, the fork lowers at ``fast_lower_speed`` and pre-tilts to it.
- Near and at contact the paper's rule is the authority, at the paper's 10 mm per estimate:
  ``lower_speed x tracking rate / 5 Hz``, at most ``fast_contact_speed_max``.
- Before withdrawing, the pallet's pitch must have settled (:func:`settled`): a sprung bed
  goes on sinking for seconds after the release, and a fork that backs out meanwhile ends
  up to 0.5 deg off the pallet (``bench/unload.py`` sweep-7 at 062c670).
- Withdrawal: the paper's speed for the first ``fast_withdraw_slow_distance``, then
  ``fast_withdraw_per_frame x tracking rate``, at most ``fast_withdraw_speed``, while the
  resting pallet's last check is fresh.

Plain functions of the controller's settings and memory; the controller calls them.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..kinematics import ForkState, TruckKinematics
from ..tracking.frame import Frame
from ..tracking.surface import SurfaceEstimate, estimate_surface
from .memory import Memory
from .params import ControllerParams

__all__ = ["surface_job", "descent_speed", "withdraw_speed", "tracking_rate", "record_pitch", "settled"]


def surface_job(kin: TruckKinematics, frame: Frame, state: ForkState) -> Callable[[], SurfaceEstimate]:
    """Measuring the landing surface on ``frame`` (fork at ``state``), to run off the loop."""
    pg = kin.pallet
    T_o_C, T_o_pallet = kin.T_o_rgbd(state), kin.T_o_pallet(state)
    return lambda: estimate_surface(frame.points_C, T_o_C, T_o_pallet, (pg.length, pg.width, pg.height))


def tracking_rate(p: ControllerParams, m: Memory, now: float) -> float:
    """The tracking rate, counted as 0 once the newest estimate is older than allowed."""
    return m.rate_hz if now - m.rate_stamp <= p.max_frame_age else 0.0


def descent_speed(p: ControllerParams, m: Memory, now: float, s: ForkState,
                  tilt_range: tuple[float, float] | None) -> float:
    """The lowering speed in fast mode; pre-tilts ``m.tilt_reference`` to the measured surface
    when ``tilt_range`` is given (a controller that adjusts the tilt)."""
    # the paper moves 10 mm per estimate (0.05 m/s at 5 Hz): keep that per estimate
    contact = max(p.lower_speed, min(p.lower_speed * tracking_rate(p, m, now) / 5.0, p.fast_contact_speed_max))
    if m.touched or m.surface is None or now - m.surface_stamp > p.surface_max_age:
        return contact
    if p.fast_pretilt and tilt_range is not None:
        m.tilt_reference = float(np.clip(m.surface.pitch, *tilt_range))
    # clearance now = measured at the frame minus the descent since, minus what the fork
    # travels at the fast speed while that measurement ages
    clearance = m.surface.clearance - (m.surface_height - s.fork_height)
    margin = p.fast_lower_speed * (now - m.surface_stamp)
    return max(p.fast_lower_speed, contact) if clearance - margin > p.fast_slow_clearance else contact


def withdraw_speed(p: ControllerParams, m: Memory, now: float, withdrawn: float) -> float:
    """The reverse speed in fast mode (the resting pallet watched by tracking)."""
    fresh = now - m.withdraw_ok_stamp <= p.max_frame_age
    if withdrawn < p.fast_withdraw_slow_distance or not fresh:
        return p.withdraw_speed
    per_frame = p.fast_withdraw_per_frame * tracking_rate(p, m, now)
    return max(p.withdraw_speed, min(per_frame, p.fast_withdraw_speed))


def record_pitch(p: ControllerParams, m: Memory, stamp: float, pitch_change: float) -> None:
    """Keep a valid ALIGNING estimate's pallet pitch (change since start, in o) for :func:`settled`."""
    if np.isfinite(pitch_change):
        m.pallet_pitch.append((stamp, float(pitch_change)))
    horizon = stamp - 2.0 * p.fast_settle_window
    while m.pallet_pitch and m.pallet_pitch[0][0] < horizon:
        m.pallet_pitch.pop(0)


def settled(p: ControllerParams, m: Memory, since: float) -> bool:
    """The pallet's pitch has stopped changing: estimates since ``since`` (the start of
    ALIGNING) span at least ``fast_settle_window`` and, over the last window, the mean of
    its second half is within ``fast_settle_max_change`` of the first half's (means, not
    extremes: one estimate's noise must not hold the withdrawal)."""
    pts = [(t, v) for t, v in m.pallet_pitch if t >= since]
    if len(pts) < 2 or pts[-1][0] - pts[0][0] < p.fast_settle_window:
        return False
    t_end = pts[-1][0]
    window = [(t, v) for t, v in pts if t >= t_end - p.fast_settle_window]
    mid = t_end - 0.5 * p.fast_settle_window
    first = [v for t, v in window if t < mid]
    second = [v for t, v in window if t >= mid]
    if not first or not second:
        return False
    return abs(float(np.mean(second)) - float(np.mean(first))) <= p.fast_settle_max_change
