"""A thin wrapper around MuJoCo's model and data: named accessors, ids looked up once.

All poses follow :mod:`palletrack.kinematics.se3` (``T_a_b`` maps points in b to a);
``W`` is the world, ``o`` the chassis frame (it moves with the chassis joint).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..kinematics import ForkState, se3
from .layout import mast_polycoef
from .model import Scene
from .names import require_id

__all__ = ["Physics", "ContactSummary", "SimulationDiverged"]


class SimulationDiverged(RuntimeError):
    """The physics produced non-finite values or MuJoCo raised a warning (bad state,
    exhausted contact/constraint memory): the run cannot be trusted."""


_WARNINGS = [w for name, w in mujoco.mjtWarning.__members__.items() if name != "mjNWARNING"]


@dataclass(frozen=True)
class ContactSummary:
    """Contact forces at one instant (normal forces, N; penetration, m).

    - ``heel_n`` / ``tip_n``: tine-pallet normal force within ``zone`` of the heel / of the
      tips (either face of the tines); ``tine_pallet_n`` over the whole tines;
    - ``heel_top_n``: tine-pallet force on the tines' top face at the heel (what a switch
      under the pallet's top deck would feel);
    - ``pallet_surface_n``: pallet (and load) on the target surface; ``pallet_ground_n``
      on the ground (a dropped pallet);
    - ``max_penetration_m``: deepest contact not involving a cabbage (>= 0);
      ``load_penetration_m``: deepest contact involving a cabbage (soft goods).
    """

    heel_n: float
    tip_n: float
    heel_top_n: float
    tine_pallet_n: float
    pallet_surface_n: float
    pallet_ground_n: float
    max_penetration_m: float
    load_penetration_m: float
    num_contacts: int


def _T_from(xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = xmat.reshape(3, 3)
    T[:3, 3] = xpos
    return T


class Physics:
    """Named accessors on a compiled :class:`~palletrack.sim.model.Scene`."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.model = m = scene.model
        self.data = mujoco.MjData(m)
        self.kin = scene.kin
        self.dt = float(m.opt.timestep)

        def jid(name):
            return require_id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

        joints = ["chassis_x", "reach", "inner_mast", "lift", "tilt"]
        self.has_bed = scene.layout.surface.kind == "bed"
        if self.has_bed:
            joints.append("bed")
        self._qadr = {n: int(m.jnt_qposadr[jid(n)]) for n in joints}
        self._vadr = {n: int(m.jnt_dofadr[jid(n)]) for n in joints}
        self._pallet_qadr = int(m.jnt_qposadr[jid("pallet")])
        self._pallet_vadr = int(m.jnt_dofadr[jid("pallet")])
        ncab = len(scene.layout.cabbage_poses0)
        self._cabbage_qadr = [int(m.jnt_qposadr[jid(f"cabbage_{i}")]) for i in range(ncab)]
        self._cabbage_vadr = [int(m.jnt_dofadr[jid(f"cabbage_{i}")]) for i in range(ncab)]
        bodies = ["chassis", "reach", "inner_mast", "carriage", "fork", "pallet"] + (["bed"] if self.has_bed else [])
        self.body = {n: require_id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in bodies}
        self.site = {n: require_id(m, mujoco.mjtObj.mjOBJ_SITE, n) for n in ("rgbd", "fork", "switch_l", "switch_r")}
        self.act = {n: require_id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in ("drive", "reach", "lift", "tilt")}
        self._lean = None  # (actuator id, CartonConfig) of a carton that leans on its pallet
        lean_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "carton_lean")
        if lean_id >= 0:
            self._lean = (lean_id, scene.cfg.sim.load.carton)
            self.body["carton"] = require_id(m, mujoco.mjtObj.mjOBJ_BODY, "carton")
        self._eq = require_id(m, mujoco.mjtObj.mjOBJ_EQUALITY, "mast_coupling")
        self._switch_adr = [
            int(m.sensor_adr[require_id(m, mujoco.mjtObj.mjOBJ_SENSOR, n)]) for n in ("switch_l", "switch_r")
        ]
        # contacts are classified by geom name: the names they are told apart by must exist
        for name in ("tine_l", "tine_r", "surface", "ground"):
            require_id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        gbody = m.geom_bodyid
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) or "" for i in range(m.ngeom)]
        self._is_tine = np.array([n.startswith("tine_") for n in names])
        self._is_pallet = gbody == self.body["pallet"]
        self._is_surface = np.array([n == "surface" or n.startswith("bed_load_") for n in names])
        self._is_ground = np.array([n == "ground" for n in names])
        self._is_cabbage = np.array([n.startswith("cabbage_") for n in names])
        self._zone = scene.cfg.sim.limit_switch.zone_length_m
        self._tine_length = scene.cfg.truck.tines.length_m
        self._tine_thickness = scene.cfg.truck.tines.thickness_m
        self._breakpoint = self.kin.geometry.mast.breakpoint
        self._segment = None
        self._warn_counts = np.zeros(len(_WARNINGS), dtype=np.int64)
        self._force6 = np.zeros(6)

    # --- state setup -----------------------------------------------------------------
    def reset(self) -> None:
        """Put every joint where the scene's layout says the episode starts."""
        m, d, lay = self.model, self.data, self.scene.layout
        mujoco.mj_resetData(m, d)
        s0 = lay.state0
        q = d.qpos
        q[self._qadr["chassis_x"]] = 0.0
        q[self._qadr["reach"]] = s0.reach
        q[self._qadr["lift"]] = s0.fork_height
        q[self._qadr["inner_mast"]] = self.kin.mast_height(s0.fork_height)
        q[self._qadr["tilt"]] = s0.tilt
        if self.has_bed:
            q[self._qadr["bed"]] = lay.surface.bed_q0
        a = self._pallet_qadr
        q[a : a + 3] = lay.T_W_pallet0[:3, 3]
        mujoco.mju_mat2Quat(q[a + 3 : a + 7], lay.T_W_pallet0[:3, :3].reshape(9).copy())
        for adr, pose in zip(self._cabbage_qadr, lay.cabbage_poses0):
            q[adr : adr + 7] = pose
        self.set_controls(drive=0.0, reach=s0.reach, lift=s0.fork_height, tilt=s0.tilt, reset_filters=True)
        self._segment = None
        self._update_mast_segment()
        mujoco.mj_forward(m, d)
        self._warn_counts[:] = [d.warning[int(w)].number for w in _WARNINGS]

    def place_pallet(self, T_W_pallet: np.ndarray) -> None:
        """Move the pallet (and the cabbages with it, rigidly) to ``T_W_pallet`` at rest.

        For tests and set-ups that need the pallet somewhere the fork did not put it.
        """
        se3.check_transform(T_W_pallet, "T_W_pallet")
        d = self.data
        T_delta = T_W_pallet @ se3.invert(self.T_W_body("pallet"))
        for adr, vadr in zip([self._pallet_qadr, *self._cabbage_qadr], [self._pallet_vadr, *self._cabbage_vadr]):
            T = np.eye(4)
            mat = np.empty(9)
            mujoco.mju_quat2Mat(mat, d.qpos[adr + 3 : adr + 7])
            T[:3, :3] = mat.reshape(3, 3)
            T[:3, 3] = d.qpos[adr : adr + 3]
            T = T_delta @ T
            d.qpos[adr : adr + 3] = T[:3, 3]
            mujoco.mju_mat2Quat(d.qpos[adr + 3 : adr + 7], T[:3, :3].reshape(9).copy())
            d.qvel[vadr : vadr + 6] = 0.0
        mujoco.mj_forward(self.model, d)

    def set_chassis_x(self, x: float) -> None:
        """Teleport the chassis along x (m, travel since the start) and stop it there."""
        d = self.data
        d.qpos[self._qadr["chassis_x"]] = x
        d.qvel[self._vadr["chassis_x"]] = 0.0
        mujoco.mj_forward(self.model, d)

    def set_controls(self, *, drive: float, reach: float, lift: float, tilt: float, reset_filters: bool = False) -> None:
        """Actuator set points: chassis velocity (m/s), reach (m), fork-height reference (m),
        tilt reference (rad). ``reset_filters`` puts the actuators' lag states on them too."""
        d, a = self.data, self.act
        d.ctrl[a["drive"]] = drive
        d.ctrl[a["reach"]] = reach
        d.ctrl[a["lift"]] = lift
        d.ctrl[a["tilt"]] = tilt
        if reset_filters:
            m = self.model
            for name in ("drive", "lift", "tilt"):
                adr = m.actuator_actadr[a[name]]
                if adr >= 0:
                    d.act[adr] = d.ctrl[a[name]]

    # --- stepping --------------------------------------------------------------------
    def _update_mast_segment(self) -> None:
        # the segment the fork will be on half a step from now (the constraint acts over the step)
        h = self.fork_height() + 0.5 * self.lift_velocity() * self.dt
        seg = h >= self._breakpoint
        if seg != self._segment:
            self.model.eq_data[self._eq, :5] = mast_polycoef(self.kin, h)
            self._segment = seg

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps, then recompute poses, contacts and sensors at the new
        state; raises :class:`SimulationDiverged` on trouble.

        The inner-mast coupling follows the fork across the mast breakpoint: near it the
        steps are taken one at a time so that the segment switches at the right step.
        """
        m, d = self.model, self.data
        if self._lean is not None:  # the carton's lean at this chunk's start (a ramp over seconds)
            d.ctrl[self._lean[0]] = -self._lean[1].lean_at(float(d.time))
        h = self.fork_height()
        reach_per_chunk = abs(d.qvel[self._vadr["lift"]]) * n * self.dt + 0.01
        if abs(h - self._breakpoint) > reach_per_chunk:
            self._update_mast_segment()
            mujoco.mj_step(m, d, nstep=n)
        else:
            for _ in range(n):
                self._update_mast_segment()
                mujoco.mj_step(m, d)
        # mj_step leaves poses, contacts and sensors at the state *before* its last
        # integration: bring them to the current state, which sensors and truth read
        mujoco.mj_forward(m, d)
        self.check()

    def check(self) -> None:
        """Raise :class:`SimulationDiverged` if the state is not finite or MuJoCo warned."""
        d = self.data
        counts = np.array([d.warning[int(w)].number for w in _WARNINGS])
        if np.any(counts > self._warn_counts):
            which = [w.name for w, c, c0 in zip(_WARNINGS, counts, self._warn_counts) if c > c0]
            self._warn_counts = counts
            raise SimulationDiverged(f"MuJoCo warning at t={d.time:.4f} s: {', '.join(which)}")
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)) and np.all(np.isfinite(d.qacc))):
            raise SimulationDiverged(f"non-finite state at t={d.time:.4f} s")

    @property
    def time(self) -> float:
        return float(self.data.time)

    def max_body_speed(self) -> float:
        """Fastest linear speed (m/s) among the free bodies (pallet, cabbages), and the
        speed of the bed's surface at 1 m from its hinge."""
        d = self.data
        v = [np.linalg.norm(d.qvel[self._pallet_vadr : self._pallet_vadr + 3])]
        for adr in self._cabbage_vadr:
            v.append(np.linalg.norm(d.qvel[adr : adr + 3]))
        if self.has_bed:
            v.append(abs(d.qvel[self._vadr["bed"]]))
        return float(max(v))

    # --- joints ----------------------------------------------------------------------
    def chassis_x(self) -> float:
        """Chassis travel along x since the start (m)."""
        return float(self.data.qpos[self._qadr["chassis_x"]])

    def chassis_velocity(self) -> float:
        return float(self.data.qvel[self._vadr["chassis_x"]])

    def reach(self) -> float:
        return float(self.data.qpos[self._qadr["reach"]])

    def fork_height(self) -> float:
        return float(self.data.qpos[self._qadr["lift"]])

    def lift_velocity(self) -> float:
        return float(self.data.qvel[self._vadr["lift"]])

    def inner_mast(self) -> float:
        return float(self.data.qpos[self._qadr["inner_mast"]])

    def tilt(self) -> float:
        return float(self.data.qpos[self._qadr["tilt"]])

    def bed_angle(self) -> float:
        """Bed hinge angle (rad, tilt sign convention); 0 without a bed."""
        return float(self.data.qpos[self._qadr["bed"]]) if self.has_bed else 0.0

    def lift_force(self) -> float:
        """Force the lift actuator applies (N, positive up)."""
        return float(self.data.actuator_force[self.act["lift"]])

    def true_state(self) -> ForkState:
        """The truck state without sensor noise (limit switch from the touch sensors)."""
        return ForkState(
            reach=self.reach(),
            fork_height=self.fork_height(),
            tilt=self.tilt(),
            limit_switch=self.switch_force() > self.scene.cfg.sim.limit_switch.threshold_n,
            odometry=self.chassis_x(),
            stamp=self.time,
        )

    # --- poses -----------------------------------------------------------------------
    def T_W_body(self, name: str) -> np.ndarray:
        b = self.body[name]
        return _T_from(self.data.xpos[b], self.data.xmat[b])

    def T_W_site(self, name: str) -> np.ndarray:
        s = self.site[name]
        return _T_from(self.data.site_xpos[s], self.data.site_xmat[s])

    def T_W_o(self) -> np.ndarray:
        return self.T_W_body("chassis")

    def T_o_pallet(self) -> np.ndarray:
        return se3.invert(self.T_W_o()) @ self.T_W_body("pallet")

    def T_o_fork(self) -> np.ndarray:
        return se3.invert(self.T_W_o()) @ self.T_W_site("fork")

    def T_o_rgbd(self) -> np.ndarray:
        return se3.invert(self.T_W_o()) @ self.T_W_site("rgbd")

    def T_W_surface(self) -> np.ndarray:
        """Surface frame S now (near edge, top face; it moves with a bed)."""
        lay = self.scene.layout.surface
        if lay.kind == "bed":
            return self.T_W_body("bed") @ lay.bed_T_bed_S
        return lay.T_W_S0

    def surface_pitch(self) -> float:
        """Pitch of the target surface in o (rad; negative: rises away from the truck)."""
        return se3.pitch(se3.invert(self.T_W_o()) @ self.T_W_surface())

    # --- sensors and contacts -----------------------------------------------------------
    def switch_force(self) -> float:
        """Summed touch-sensor reading of the two heel zones (N)."""
        d = self.data
        return float(sum(d.sensordata[a] for a in self._switch_adr))

    def contacts(self) -> ContactSummary:
        """Classify the current contacts (tine-pallet at heel/tip, pallet-surface, ...)."""
        m, d = self.model, self.data
        n = d.ncon
        if n == 0:
            return ContactSummary(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)
        con = d.contact
        g = np.asarray(con.geom[:n])
        dist = np.asarray(con.dist[:n])
        efc = np.asarray(con.efc_address[:n])
        g1, g2 = g[:, 0], g[:, 1]
        tine = self._is_tine[g1] | self._is_tine[g2]
        pallet = self._is_pallet[g1] | self._is_pallet[g2]
        surface = self._is_surface[g1] | self._is_surface[g2]
        ground = self._is_ground[g1] | self._is_ground[g2]
        active = efc >= 0

        def normal_forces(mask: np.ndarray) -> np.ndarray:
            idx = np.flatnonzero(mask & active)
            out = np.empty(len(idx))
            for k, i in enumerate(idx):
                mujoco.mj_contactForce(m, d, int(i), self._force6)
                out[k] = self._force6[0]
            return idx, out

        idx, f = normal_forces(tine & pallet)
        heel = tip = heel_top = 0.0
        if len(idx):
            T_fork_W = se3.invert(self.T_W_site("fork"))
            p_f = se3.transform_points(T_fork_W, np.asarray(con.pos[:n])[idx])
            at_heel = p_f[:, 0] < self._zone
            at_tip = p_f[:, 0] > self._tine_length - self._zone
            on_top = p_f[:, 2] > -self._tine_thickness / 2
            heel = float(f[at_heel].sum())
            tip = float(f[at_tip].sum())
            heel_top = float(f[at_heel & on_top].sum())
        tine_pallet = float(f.sum())
        _, fs = normal_forces(pallet & surface)
        _, fg = normal_forces((pallet | self._is_cabbage[g1] | self._is_cabbage[g2]) & ground)
        cab = self._is_cabbage[g1] | self._is_cabbage[g2]
        pen = float(max(0.0, -dist[~cab].min())) if np.any(~cab) else 0.0
        load_pen = float(max(0.0, -dist[cab].min())) if np.any(cab) else 0.0
        return ContactSummary(heel, tip, heel_top, tine_pallet, float(fs.sum()), float(fg.sum()), pen, load_pen, int(n))
