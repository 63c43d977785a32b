"""The tracker's accuracy cases and the tall-load descents, shared by tests and studies.

- :data:`ACCURACY_CORNERS` and :func:`accuracy_random_cases`: the accuracy suite (tracker
  issue): the pallet displaced off the fork-carried pose by a relative pitch of +-6 deg, a
  height offset of 0-80 mm, after a fork descent of up to 300 mm and a tilt change of
  +-5 deg since ``start`` (the corners and the centre of that range, and seeded random
  cases with pivots at the near edge, centre or far edge and a little roll);
  :func:`displaced_frame` renders one.
- :func:`tall_load_descent`: issue 14's tall-load descent: the fork lowers 0.2 m and
  tilts to -3 deg while the pallet pivots on its far bottom edge to -2.8 deg;
  :func:`sensor_clouds`: the same frames seen by every configured sensor (with
  :func:`leaning_load`, a load that leans on its pallet as it goes).
"""

from __future__ import annotations

import math
from typing import Iterator

import numpy as np

from ..kinematics import ForkState, TruckKinematics, se3
from .camera import SyntheticDepthCamera
from .scene import SceneModel, displaced_pallet_pose, ground_plane, support_plane
from .sensors import bed_edge, render_sensors
from .sequence import SyntheticFrame, descent_sequence, ground_truth

__all__ = [
    "ACCURACY_CORNERS",
    "accuracy_random_cases",
    "displaced_frame",
    "TALL_LOAD_MODES",
    "tall_load_descent",
    "sensor_clouds",
    "leaning_load",
]

#: (descent m, tilt change deg, relative pitch deg, height offset m): the corners of the
#: accuracy range and its centre.
ACCURACY_CORNERS = [
    (descent, tilt, pitch, offset)
    for descent in (0.0, 0.3)
    for tilt in (-5.0, 5.0)
    for pitch in (-6.0, 6.0)
    for offset in (0.0, 0.08)
] + [(0.15, 0.0, 0.0, 0.04)]


def accuracy_random_cases(n: int, seed: int) -> list[dict]:
    """``n`` seeded cases (keyword arguments of :func:`displaced_frame` plus ``load`` and
    ``sigma``): carton or irregular load, sigma 2 or 5 mm, pivots near/centre/far, roll +-1 deg."""
    rng = np.random.default_rng(seed)
    cases = []
    for k in range(n):
        cases.append(
            dict(
                load=("carton", "irregular")[k % 2],
                sigma=(0.002, 0.005)[(k // 2) % 2],
                descent=rng.uniform(0.0, 0.3),
                tilt_deg=rng.uniform(-5.0, 5.0),
                pitch_deg=rng.uniform(-6.0, 6.0),
                offset=rng.uniform(0.0, 0.08),
                pivot_x=rng.choice([-0.55, 0.0, 0.55]),
                roll_deg=rng.uniform(-1.0, 1.0),
                seed=int(rng.integers(1000)),
            )
        )
    return cases


def displaced_frame(
    kin: TruckKinematics,
    camera: SyntheticDepthCamera,
    model: SceneModel,
    pallet_height: float,
    state0: ForkState,
    descent: float,
    tilt_deg: float,
    pitch_deg: float,
    offset: float,
    *,
    pivot_x: float = 0.0,
    roll_deg: float = 0.0,
    others=(),
) -> SyntheticFrame:
    """A frame after the fork went down by ``descent`` and tilted by ``tilt_deg`` from
    ``state0``, the pallet pitched/rolled about ``pivot_x`` and risen so that its centre
    sits ``offset`` above the fork-carried pose (the pivot's share included). A lifted or
    turned pallet rests on a surface under its bottom, a carried one has the ground below.
    ``others``: more bodies for :meth:`SyntheticDepthCamera.render` given in the pallet
    frame (e.g. a load that moved on it), as (model, T_pallet_body)."""
    state = ForkState(reach=state0.reach, fork_height=state0.fork_height - descent, tilt=math.radians(tilt_deg), limit_switch=True)
    carried = kin.T_o_pallet(state)
    pitch, roll = math.radians(pitch_deg), math.radians(roll_deg)
    tipped = displaced_pallet_pose(carried, pitch, 0.0, pivot_x, roll)
    T = displaced_pallet_pose(carried, pitch, offset - (tipped[2, 3] - carried[2, 3]), pivot_x, roll)
    lifted = offset > 0 or pitch_deg != 0 or roll_deg != 0
    planes = (support_plane(T, pallet_height),) if lifted else (ground_plane(),)
    bodies = [(m, T @ T_pallet_body) for m, T_pallet_body in others]
    points_C = camera.render(kin.T_o_rgbd(state), model, T, planes, others=bodies)
    return SyntheticFrame(points_C, state, T, ground_truth(kin, state, state0, T), planes)


#: How the tall-load descent goes: ``pivot``: the far edge touches at once and the pallet
#: turns over the whole 0.2 m; ``land``: carried for 40 % of it, then turning over 80 mm
#: of fork travel and resting while the fork goes on down.
TALL_LOAD_MODES = {"pivot": dict(landing_fraction=0.0, settle_descent=0.2), "land": dict(landing_fraction=0.4, settle_descent=0.08)}


def tall_load_descent(
    kin: TruckKinematics,
    camera: SyntheticDepthCamera,
    model: SceneModel,
    pallet_height: float,
    start_height: float,
    num_frames: int,
    mode: str = "pivot",
    rate_hz: float = 5.0,
) -> Iterator[SyntheticFrame]:
    """Issue 14's descent in ``num_frames`` frames (the first to ``start`` on): the fork
    lowers 0.2 m from ``start_height`` and tilts to -3 deg while the pallet pivots on its
    far bottom edge to -2.8 deg (an "up" surface)."""
    if num_frames < 2:
        raise ValueError("tall_load_descent: at least 2 frames")
    speed = 0.2 * rate_hz / (num_frames - 1)
    return descent_sequence(
        kin, camera, model, pallet_height, start_height=start_height, descent=0.2, speed=speed, rate_hz=rate_hz,
        surface_pitch=math.radians(-2.8), tilt_follow=3.0 / 2.8, **TALL_LOAD_MODES[mode],
    )


def sensor_clouds(
    kin: TruckKinematics, sensors, casters: dict, model: SceneModel, frames: list[SyntheticFrame], bodies=None
) -> list[dict]:
    """Each frame seen by every sensor (name -> cloud), the surface ending at the pallet's
    near face at the first frame (a bed's edge: a sensor low on the chassis sees the pallet
    over it rather than the bed's underside). ``bodies``: per frame, more bodies as
    (model, pose in the pallet frame) (e.g. a load moving on the pallet, :func:`leaning_load`)."""
    edge = kin.T_o_pallet(frames[0].state)[0, 3] - kin.pallet.length / 2.0
    out = []
    for k, f in enumerate(frames):
        others = [(m, f.T_o_pallet @ T) for m, T in bodies[k]] if bodies is not None else ()
        out.append(render_sensors(casters, sensors, kin, f.state, model, f.T_o_pallet, [bed_edge(q, edge) for q in f.planes], others))
    return out


def leaning_load(load: SceneModel, lean: float, num_frames: int, full_at: int | None = None) -> list[list[tuple[SceneModel, np.ndarray]]]:
    """Per frame, the load leaning back about its near bottom edge on the pallet by ``lean``
    (rad) times ``k / full_at`` (default the last frame), held from ``full_at`` on: the
    ``bodies`` of :func:`sensor_clouds` for a load that does not ride its pallet rigidly."""
    full = full_at or num_frames - 1
    edge = se3.translation(load.bounds()[0][0], 0.0, 0.0)
    return [[(load, edge @ se3.rot_y(-lean * min(k, full) / full) @ se3.invert(edge))] for k in range(num_frames)]
