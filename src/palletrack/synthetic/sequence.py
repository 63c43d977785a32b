"""Ground truth and scripted sequences for tests and benchmarks.

:func:`ground_truth` says what a perfect tracker would report for a known pallet pose
(:class:`TrackerTruth`, from :func:`palletrack.kinematics.pallet_relative_to_fork`, the
definition the tracker's estimate uses too);
:func:`descent_sequence` scripts a descent: the fork goes down at a constant speed, the
pallet lands on an inclined surface, tips onto it while the fork keeps going down, and the
fork tilt follows the pallet part of the way. The motion is kinematic (no physics): what
matters here is that every frame has a known pallet pose and frame-to-frame motion of the
size the tracker meets at camera rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from ..kinematics import ForkState, TruckKinematics, pallet_relative_to_fork, se3
from .camera import SyntheticDepthCamera
from .scene import Plane, SceneModel, displaced_pallet_pose, ground_plane, support_plane

__all__ = ["TrackerTruth", "ground_truth", "SyntheticFrame", "descent_sequence", "displaced_case"]


@dataclass(frozen=True)
class TrackerTruth:
    """What a perfect tracker would report for a synthetic frame (radians, metres): the
    fields of :class:`~palletrack.tracking.TrackingEstimate` it is compared with. (The
    simulator's richer truth is :class:`palletrack.sim.GroundTruth`.)"""

    relative_tilt: float
    pallet_tilt_change: float
    height_offset: float
    relative_roll: float
    T_o_pallet: np.ndarray = field(repr=False)


def ground_truth(kin: TruckKinematics, state: ForkState, state0: ForkState, T_o_pallet: np.ndarray) -> TrackerTruth:
    """Truth for a pallet at ``T_o_pallet`` when the fork is at ``state`` (``state0``: at
    ``start``, when the pallet lay flat on the fork)."""
    rel = pallet_relative_to_fork(kin.T_o_fork(state), T_o_pallet, kin.T_o_pallet(state))
    return TrackerTruth(
        relative_tilt=rel.relative_tilt,
        pallet_tilt_change=se3.pitch(T_o_pallet) - se3.pitch(kin.T_o_pallet(state0)),
        height_offset=rel.height_offset,
        relative_roll=rel.relative_roll,
        T_o_pallet=np.array(T_o_pallet, dtype=np.float64),
    )


@dataclass(frozen=True)
class SyntheticFrame:
    """One rendered frame: the organized cloud, the truck state, the true pallet pose."""

    points_C: np.ndarray
    state: ForkState
    T_o_pallet: np.ndarray
    truth: TrackerTruth
    planes: tuple[Plane, ...] = field(default=(), repr=False)


def descent_sequence(
    kin: TruckKinematics,
    camera: SyntheticDepthCamera,
    model: SceneModel,
    pallet_height: float,
    *,
    start_height: float = 1.2,
    descent: float = 0.3,
    speed: float = 0.05,
    rate_hz: float = 30.0,
    landing_fraction: float = 0.4,
    surface_pitch: float = math.radians(-3.0),
    settle_descent: float = 0.08,
    tilt_follow: float = 0.5,
    reach: float = 0.1,
) -> Iterator[SyntheticFrame]:
    """Frames of a descent of ``descent`` metres at ``speed`` m/s seen at ``rate_hz``.

    The pallet is carried flat until ``landing_fraction`` of the descent, when its far
    bottom edge touches the inclined surface (pitch ``surface_pitch`` in o); it then tips
    about that edge onto the surface over the next ``settle_descent`` metres of fork travel
    (keep ``settle_descent`` above ``length * sin|surface_pitch|``, or the pallet's near end
    would sink faster than the fork) and stays put in o while the fork goes on down
    (``height_offset`` grows). The fork tilt moves ``tilt_follow`` of the way
    to the surface pitch over the same stretch. The first frame is the one to ``start`` on.
    """
    n = int(round(descent / speed * rate_hz)) + 1
    h_land = start_height - landing_fraction * descent
    state0 = ForkState(reach=reach, fork_height=start_height, tilt=0.0, limit_switch=True, stamp=0.0)
    T_o_landed = kin.T_o_pallet(ForkState(reach=reach, fork_height=h_land, tilt=0.0, limit_switch=True))
    pivot = dict(pivot_x=kin.pallet.length / 2.0, pivot_z=-pallet_height)  # far bottom edge

    def landed(s: float) -> np.ndarray:
        return displaced_pallet_pose(T_o_landed, s * surface_pitch, 0.0, **pivot)

    planes = (support_plane(landed(1.0), pallet_height),)  # the inclined surface, there all along
    for k in range(n):
        t = k / rate_hz
        h = start_height - speed * t
        s = 0.0 if h > h_land else min((h_land - h) / settle_descent, 1.0)
        tilt = tilt_follow * surface_pitch * s
        state = ForkState(reach=reach, fork_height=h, tilt=tilt, limit_switch=s < 1.0, stamp=t)
        T_o_pallet = kin.T_o_pallet(state) if h > h_land else landed(s)
        points_C = camera.render(kin.T_o_rgbd(state), model, T_o_pallet, planes)
        yield SyntheticFrame(points_C, state, T_o_pallet, ground_truth(kin, state, state0, T_o_pallet), planes)


def displaced_case(
    kin: TruckKinematics,
    camera: SyntheticDepthCamera,
    model: SceneModel,
    pallet_height: float,
    *,
    start_height: float = 1.2,
    descent: float = 0.0,
    tilt_change: float = 0.0,
    relative_pitch: float = 0.0,
    height_offset: float = 0.0,
    pivot_x: float = 0.0,
    relative_roll: float = 0.0,
    reach: float = 0.1,
) -> tuple[SyntheticFrame, SyntheticFrame]:
    """Two frames: the pallet flat on the fork at ``start_height`` (tilt 0), and after the
    fork went down by ``descent`` and tilted by ``tilt_change``, with the pallet moved off
    the fork-carried pose by :func:`~palletrack.synthetic.displaced_pallet_pose`
    (``relative_pitch``, ``height_offset``, ``pivot_x``, ``relative_roll``). A lifted
    pallet rests on a surface under its bottom; a carried one has the ground below.
    """
    state0 = ForkState(reach=reach, fork_height=start_height, tilt=0.0, limit_switch=True)
    state = ForkState(reach=reach, fork_height=start_height - descent, tilt=tilt_change, limit_switch=height_offset <= 0.0)
    T0 = kin.T_o_pallet(state0)
    planes0 = (ground_plane(),)
    first = SyntheticFrame(
        camera.render(kin.T_o_rgbd(state0), model, T0, planes0), state0, T0, ground_truth(kin, state0, state0, T0), planes0
    )
    T = displaced_pallet_pose(kin.T_o_pallet(state), relative_pitch, height_offset, pivot_x, relative_roll)
    lifted = height_offset > 0.0 or relative_pitch != 0.0 or relative_roll != 0.0
    planes = (support_plane(T, pallet_height),) if lifted else (ground_plane(),)
    second = SyntheticFrame(camera.render(kin.T_o_rgbd(state), model, T, planes), state, T, ground_truth(kin, state, state0, T), planes)
    return first, second
