"""Ground truth: what really happened, measured on the physics (never shown to a controller).

The pallet–fork relative tilt, roll and height offset come from
:func:`palletrack.kinematics.pallet_relative_to_fork`, the one definition the tracker's
estimate and the synthetic scenes use too. "Where the fork would carry the pallet" is
where the pallet really sat on the fork when the scene was built
(``SceneLayout.T_fork_pallet0``), so a pallet placed off its configured spot (a fault) has
a true height offset of zero while it is carried.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinematics import pallet_relative_to_fork, se3
from .model import Scene
from .physics import Physics

__all__ = ["GroundTruth", "TruthMeter"]


@dataclass(frozen=True, kw_only=True)
class GroundTruth:
    """What really happened at time ``t`` (SI units, radians; poses in o).

    - ``T_o_pallet``: the pallet frame (top-surface centre); ``pallet_pitch``/``pallet_roll``
      its pitch and roll in o (:func:`se3.pitch` convention: positive = far end down);
    - ``T_o_fork``, ``fork_pitch``, ``fork_roll``: the fork frame (heel, tines' top); ``tilt``,
      ``fork_height``, ``reach``: the true joint values; ``chassis_x``: travel since the start;
    - ``relative_tilt`` / ``relative_roll``: pitch / roll of the pallet in the fork's frame
      (:func:`~palletrack.kinematics.pallet_relative_to_fork`);
    - ``height_offset``: how far the pallet's top sits above where the fork carried it at the
      start (z in o; ~0 while carried, grows once the pallet rests and the fork goes on down);
    - ``touched_down``/``touchdown_time``: whether (since when) the pallet has touched the target
      surface (first pallet-surface force above ``sim.touchdown_force_n``);
      ``pallet_displacement``: in-plane travel (m) of the pallet's bottom centre on the
      surface since touchdown (0 before); ``pallet_displacement_xy``: the same as a vector in
      the surface frame (x along the surface away from the truck);
    - ``tip_clearance``: how far the fork tips are behind the pallet's near face, along the
      pallet (m, negative while the tines are inside);
    - ``limit_switch``/``switch_force``: the heel switch's truth and its touch reading (N);
    - ``heel_force``/``tip_force``: tine-pallet normal force near the heel / the tips (N),
      ``tine_pallet_force`` over the whole tines, ``pallet_surface_force`` pallet on surface;
    - ``lift_force``: force in the lift chain (N; 0 = slack);
    - ``surface_pitch``: the target surface's pitch in o now (a bed moves);
    - ``max_penetration``: deepest contact in the scene not involving a cabbage (m);
      ``load_penetration``: deepest contact involving a cabbage (m; 0 without).
    """

    t: float
    T_o_pallet: np.ndarray
    pallet_pitch: float
    pallet_roll: float
    T_o_fork: np.ndarray
    fork_pitch: float
    fork_roll: float
    tilt: float
    fork_height: float
    reach: float
    chassis_x: float
    relative_tilt: float
    relative_roll: float
    height_offset: float
    touched_down: bool
    touchdown_time: float | None
    pallet_displacement: float
    pallet_displacement_xy: np.ndarray
    tip_clearance: float
    limit_switch: bool
    switch_force: float
    heel_force: float
    tip_force: float
    tine_pallet_force: float
    pallet_surface_force: float
    lift_force: float
    surface_pitch: float
    max_penetration: float
    load_penetration: float


#: The scalar fields of :class:`GroundTruth` an episode log keeps as series.
TRUTH_SERIES = (
    "fork_height", "tilt", "reach", "chassis_x", "pallet_pitch", "pallet_roll", "fork_pitch", "relative_tilt",
    "relative_roll", "height_offset", "pallet_displacement", "tip_clearance", "switch_force", "heel_force",
    "tip_force", "tine_pallet_force", "pallet_surface_force", "lift_force", "surface_pitch", "max_penetration",
    "load_penetration",
)


class TruthMeter:
    """Measures :class:`GroundTruth` on ``physics``; remembers the pallet's touchdown.

    Call :meth:`reset` at the start of an episode and :meth:`measure` after every step:
    the touchdown is detected on the measurements it is given.
    """

    def __init__(self, physics: Physics, scene: Scene):
        self.physics = physics
        self.kin = scene.kin
        self.layout = scene.layout
        self.touchdown_force = scene.cfg.sim.touchdown_force_n
        p = scene.cfg.pallet
        self._bottom_P = np.array([[0.0, 0.0, -p.height_m]])
        self._near_face_x = -p.length_m / 2.0
        self._tip_fork = np.array([[self.kin.geometry.tine_length, 0.0, 0.0]])
        self.reset()

    def reset(self) -> None:
        self.touchdown_time: float | None = None
        self._touchdown_p_S: np.ndarray | None = None

    def measure(self, t: float) -> GroundTruth:
        ph = self.physics
        T_o_W = se3.invert(ph.T_W_o())
        T_W_pallet = ph.T_W_body("pallet")
        T_o_pallet = T_o_W @ T_W_pallet
        T_o_fork = T_o_W @ ph.T_W_site("fork")
        c = ph.contacts()
        st = ph.true_state()
        bottom_W = se3.transform_points(T_W_pallet, self._bottom_P)
        p_S = se3.transform_points(se3.invert(ph.T_W_surface()), bottom_W)[0]
        if self.touchdown_time is None and c.pallet_surface_n > self.touchdown_force:
            self.touchdown_time = t
            self._touchdown_p_S = p_S
        disp_xy = p_S[:2] - self._touchdown_p_S[:2] if self._touchdown_p_S is not None else np.zeros(2)
        tip_o = se3.transform_points(T_o_fork, self._tip_fork)
        tip_P = se3.transform_points(se3.invert(T_o_pallet), tip_o)[0]
        rel = pallet_relative_to_fork(T_o_fork, T_o_pallet, T_o_fork @ self.layout.T_fork_pallet0)
        return GroundTruth(
            t=t,
            T_o_pallet=T_o_pallet,
            pallet_pitch=se3.pitch(T_o_pallet),
            pallet_roll=se3.roll(T_o_pallet),
            T_o_fork=T_o_fork,
            fork_pitch=se3.pitch(T_o_fork),
            fork_roll=se3.roll(T_o_fork),
            tilt=st.tilt,
            fork_height=st.fork_height,
            reach=st.reach,
            chassis_x=st.odometry,
            relative_tilt=rel.relative_tilt,
            relative_roll=rel.relative_roll,
            height_offset=rel.height_offset,
            touched_down=self.touchdown_time is not None,
            touchdown_time=self.touchdown_time,
            pallet_displacement=float(np.hypot(*disp_xy)),
            pallet_displacement_xy=disp_xy,
            tip_clearance=float(self._near_face_x - tip_P[0]),
            limit_switch=st.limit_switch,
            switch_force=ph.switch_force(),
            heel_force=c.heel_n,
            tip_force=c.tip_n,
            tine_pallet_force=c.tine_pallet_n,
            pallet_surface_force=c.pallet_surface_n,
            lift_force=ph.lift_force(),
            surface_pitch=ph.surface_pitch(),
            max_penetration=c.max_penetration_m,
            load_penetration=c.load_penetration_m,
        )
