"""The MJCF writer: reach truck, pallet, load and target surface as MuJoCo XML.

Nothing here is hand-kept XML: :class:`MjcfBuilder` writes the scene from the same
config the kinematics use, so that the simulated camera sits at ``kin.T_o_rgbd(state)``
and the simulated fork at ``kin.T_o_fork(state)``. :func:`palletrack.sim.model.build_scene`
drives it. Geom groups: :data:`GROUP_SCENE` (surface, pallet, load), :data:`GROUP_TINES`,
:data:`GROUP_TRUCK` (structure the camera does not see).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from ..config import Config, ConfigError
from ..kinematics import CameraIntrinsics, ForkState, make_camera, make_kinematics, make_sensors, se3
from .layout import GRAVITY, SurfaceLayout, mast_polycoef
from .suspension import bed_spring

#: The leaning carton's servo stiffness (N m/rad): a 500 kg, 1.0 m deep carton sags 1.2 mrad on it.
_LEAN_STIFFNESS = 2.0e6

__all__ = ["GROUP_SCENE", "GROUP_TINES", "GROUP_TRUCK", "STEEL_DENSITY", "MjcfBuilder", "mjcf_values", "sensor_site"]

GROUP_SCENE = 0
GROUP_TINES = 1
GROUP_TRUCK = 2
STEEL_DENSITY = 7850.0


def sensor_site(name: str) -> str:
    """The MJCF site (and camera) of the configured sensor ``name``."""
    return f"sensor_{name}"


def mjcf_values(*values) -> str:
    """Numbers as MJCF writes them: space separated, 10 significant digits."""
    flat = []
    for v in values:
        flat.extend(np.atleast_1d(np.asarray(v, dtype=np.float64)).tolist())
    return " ".join(f"{x:.10g}" for x in flat)


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R[:3, :3], dtype=np.float64).reshape(9))
    return q



class MjcfBuilder:
    """Writes the scene element by element; ``root`` is the MJCF tree."""


    def __init__(self, cfg: Config, seed: int):
        self.cfg = cfg
        self.s = cfg.sim
        self.kin = make_kinematics(cfg)
        self.rng = np.random.default_rng(seed)
        self.root = ET.Element("mujoco", model="palletrack_unload")

    # --- small helpers ----------------------------------------------------------------
    def geom(self, parent, name, size, pos=(0, 0, 0), quat=None, kind="box", group=GROUP_SCENE,
             collide=True, **attrs):
        a = {"name": name, "type": kind, "size": mjcf_values(size), "pos": mjcf_values(pos), "group": str(group)}
        if quat is not None:
            a["quat"] = mjcf_values(quat)
        if not collide:
            a["contype"] = "0"
            a["conaffinity"] = "0"
        a.update({k: (v if isinstance(v, str) else mjcf_values(v)) for k, v in attrs.items()})
        return ET.SubElement(parent, "geom", a)

    @staticmethod
    def inertial(body, mass, pos=(0, 0, 0), box=(0.5, 0.5, 0.5)):
        bx, by, bz = box
        I = mass / 12.0 * np.array([by**2 + bz**2, bx**2 + bz**2, bx**2 + by**2])
        ET.SubElement(body, "inertial", pos=mjcf_values(pos), mass=mjcf_values(mass), diaginertia=mjcf_values(I))

    # --- scene parts ------------------------------------------------------------------
    def header(self):
        s, c = self.s, self.s.contact
        ET.SubElement(self.root, "compiler", angle="radian", autolimits="true")
        ET.SubElement(
            self.root,
            "option",
            timestep=mjcf_values(1.0 / s.physics_hz),
            integrator=c.integrator,
            cone=c.cone,
            impratio=mjcf_values(c.impratio),
            solver=c.solver,
            iterations=str(c.solver_iterations),
            tolerance=mjcf_values(c.solver_tolerance),
            gravity=mjcf_values(0, 0, -GRAVITY),
        )
        ET.SubElement(self.root, "size", memory="64M")
        vis = ET.SubElement(self.root, "visual")
        ET.SubElement(vis, "global", offwidth=str(self.cfg.camera.width_px), offheight=str(self.cfg.camera.height_px))
        ET.SubElement(vis, "map", znear="0.02", zfar="40")
        ET.SubElement(self.root, "statistic", extent="5", center="1 0 1")
        default = ET.SubElement(self.root, "default")
        ET.SubElement(default, "geom", solref=mjcf_values(c.solref_time_s, 1.0), condim="3")
        self.world = ET.SubElement(self.root, "worldbody")
        ET.SubElement(self.world, "light", pos="0 0 6", dir="0 0 -1", directional="true")
        self.geom(self.world, "ground", (30, 30, 0.1), kind="plane", friction=(self.s.contact.ground_friction, 0.005, 1e-4),
                  priority="2", rgba=(0.5, 0.5, 0.5, 1))

    def truck(self, chassis_x: float, state0: ForkState):
        s, kin, g = self.s, self.kin, self.kin.geometry
        tines = self.cfg.truck.tines
        truck_rgba = (0.9, 0.6, 0.1, 1)
        chassis = ET.SubElement(self.world, "body", name="chassis", pos=mjcf_values(chassis_x, 0, 0))
        ET.SubElement(chassis, "joint", name="chassis_x", type="slide", axis="1 0 0")
        self.inertial(chassis, s.drive.chassis_mass_kg, pos=(-0.6, 0, 0.5), box=(1.6, 1.2, 1.0))
        self.geom(chassis, "chassis_body", (0.8, 0.55, 0.5), pos=(-0.6, 0, 0.5), group=GROUP_TRUCK,
                  collide=False, rgba=truck_rgba)

        reach = ET.SubElement(chassis, "body", name="reach", pos=mjcf_values(g.reach_base_x, 0, 0))
        ET.SubElement(reach, "joint", name="reach", type="slide", axis="1 0 0", range=mjcf_values(g.reach_range))
        self.inertial(reach, s.reach.mass_kg, pos=(-0.1, 0, 1.0), box=(0.2, 1.0, 2.0))
        for side in (-1, 1):  # outer mast rails
            self.geom(reach, f"outer_mast_{'lr'[side > 0]}", (0.04, 0.05, 1.1), pos=(-0.12, side * 0.45, 1.1),
                      group=GROUP_TRUCK, collide=False, rgba=(0.3, 0.3, 0.3, 1))

        inner = ET.SubElement(reach, "body", name="inner_mast", pos="0 0 0", gravcomp="1")
        ET.SubElement(inner, "joint", name="inner_mast", type="slide", axis="0 0 1")
        self.inertial(inner, 1.0, pos=(-0.06, 0, 1.1), box=(0.1, 0.9, 2.2))
        for side in (-1, 1):
            self.geom(inner, f"inner_mast_{'lr'[side > 0]}", (0.03, 0.04, 1.1), pos=(-0.06, side * 0.38, 1.1),
                      group=GROUP_TRUCK, collide=False, rgba=(0.4, 0.4, 0.4, 1))
        self.depth_camera(inner, "rgbd", g.T_inr_C, make_camera(self.cfg))

        ax, az = g.tilt_axis_from_heel
        carriage = ET.SubElement(reach, "body", name="carriage", pos=mjcf_values(g.heel_x + ax, 0, az))
        ET.SubElement(carriage, "joint", name="lift", type="slide", axis="0 0 1", range=mjcf_values(g.fork_height_range))
        self.inertial(carriage, s.lift.carriage_mass_kg, pos=(-0.02, 0, 0.3), box=(0.1, 1.0, 0.6))
        self.geom(carriage, "carriage_plate", (0.02, 0.5, 0.3), pos=(-0.02, 0, 0.3), group=GROUP_TRUCK,
                  collide=False, rgba=truck_rgba)

        fork = ET.SubElement(carriage, "body", name="fork", pos="0 0 0")
        ET.SubElement(fork, "joint", name="tilt", type="hinge", axis="0 1 0", range=mjcf_values(g.tilt_range),
                      damping=mjcf_values(s.tilt.joint_damping_nm_s_per_rad), armature=mjcf_values(s.tilt.armature_kg_m2))
        T_tilt_fork = kin.T_tilt_fork
        hx, hz = T_tilt_fork[0, 3], T_tilt_fork[2, 3]  # heel in the tilt frame
        ET.SubElement(fork, "site", name="fork", pos=mjcf_values(hx, 0, hz), size="0.02", group="4")
        tf = (s.contact.tine_friction, 0.005, 1e-4)
        L, w, th = tines.length_m, tines.width_m, tines.thickness_m
        zone = s.limit_switch.zone_length_m
        for name, y in (("l", tines.spacing_m / 2.0), ("r", -tines.spacing_m / 2.0)):
            self.geom(fork, f"tine_{name}", (L / 2, w / 2, th / 2), pos=(hx + L / 2, y, hz - th / 2),
                      group=GROUP_TINES, priority="1", friction=tf, density=mjcf_values(STEEL_DENSITY),
                      solref=mjcf_values(s.contact.tine_solref_time_s, 1.0), rgba=(0.2, 0.2, 0.25, 1))
            # vertical shank of the L-shaped tine, up the carriage
            self.geom(fork, f"shank_{name}", (th / 2, w / 2, 0.3), pos=(hx - th / 2, y, hz - th + 0.3),
                      group=GROUP_TRUCK, collide=False, density=mjcf_values(STEEL_DENSITY), rgba=(0.2, 0.2, 0.25, 1))
            # the limit switch's touch zone on the tine's top at the heel
            # (wider than the tine and starting behind the heel, so that contact points on
            # the tine's edges never sit on the zone's boundary)
            ET.SubElement(fork, "site", name=f"switch_{name}", type="box", pos=mjcf_values(hx + zone / 2 - 0.005, y, hz),
                          size=mjcf_values(zone / 2 + 0.005, w / 2 + 0.01, 0.005), group="4")
        # load backrest just behind the heel: stops a pallet sliding back off the tines
        self.geom(fork, "backrest", (0.02, 0.55, 0.4), pos=(hx - th - 0.02, 0, hz + 0.4), group=GROUP_TRUCK,
                  priority="1", friction=tf, mass="40", rgba=truck_rgba)

        self.sensors({"o": chassis, "inr": inner, "tilt": fork})

    def depth_camera(self, body, name: str, T_link_C: np.ndarray, intr: CameraIntrinsics):
        """A site (the optical frame C) and an MJCF camera with the same pinhole intrinsics."""
        ET.SubElement(body, "site", name=name, pos=mjcf_values(T_link_C[:3, 3]), quat=mjcf_values(_quat(T_link_C)), size="0.02",
                      group="4")
        # MuJoCo cameras look along -z with +y up: the optical frame turned half a turn about x.
        R_cam = T_link_C[:3, :3] @ se3.rot_x(math.pi)[:3, :3]
        pixel = 1e-5  # any sensor pixel pitch: only the ratios focal/pitch matter
        ET.SubElement(
            body,
            "camera",
            name=name,
            pos=mjcf_values(T_link_C[:3, 3]),
            quat=mjcf_values(_quat(R_cam)),
            resolution=f"{intr.width} {intr.height}",
            sensorsize=mjcf_values(intr.width * pixel, intr.height * pixel),
            focal=mjcf_values(intr.fx * pixel, intr.fy * pixel),
            principal=mjcf_values((intr.cx - (intr.width - 1) / 2.0) * pixel, ((intr.height - 1) / 2.0 - intr.cy) * pixel),
        )

    def sensors(self, bodies: dict):
        """Every sensor of ``sensors:`` on the body of its link (``sensor_<name>``: a site in
        its frame S, and for a depth camera an MJCF camera too); ``rgbd`` stays the mast
        camera of ``camera:``."""
        if not self.cfg.sensors:
            return
        for sensor in make_sensors(self.cfg):
            name = sensor_site(sensor.name)
            if sensor.camera is not None:
                self.depth_camera(bodies[sensor.link], name, sensor.T_link_S, sensor.camera)
            else:
                T = sensor.T_link_S
                ET.SubElement(bodies[sensor.link], "site", name=name, pos=mjcf_values(T[:3, 3]), quat=mjcf_values(_quat(T)),
                              size="0.03", group="4")

    def pallet(self, T_W_pallet: np.ndarray):
        """The JIS T11 pallet (frame: centre of the top surface) and the load on it."""
        p, pm, s = self.cfg.pallet, self.s.pallet_model, self.s
        body = ET.SubElement(self.world, "body", name="pallet", pos=mjcf_values(T_W_pallet[:3, 3]), quat=mjcf_values(_quat(T_W_pallet)))
        ET.SubElement(body, "freejoint", name="pallet")
        L, W, H, d, op = p.length_m, p.width_m, p.height_m, p.deck_thickness_m, p.fork_opening_m
        parts = []  # (name, half size, pos)
        n, bw = pm.top_boards, pm.top_board_width_m
        for i in range(n):
            x = -L / 2 + bw / 2 + i * (L - bw) / (n - 1)
            parts.append((f"top_{i}", (bw / 2, W / 2, d / 2), (x, 0, -d / 2)))
        sw = pm.stringer_width_m
        for i, y in enumerate((-W / 2 + sw / 2, 0.0, W / 2 - sw / 2)):
            parts.append((f"stringer_{i}", (L / 2, sw / 2, op / 2), (0, y, -d - op / 2)))
        n, bw = pm.bottom_boards, pm.bottom_board_width_m
        for i in range(n):
            x = -L / 2 + bw / 2 + i * (L - bw) / (n - 1)
            parts.append((f"bottom_{i}", (bw / 2, W / 2, d / 2), (x, 0, -H + d / 2)))
        volumes = np.array([8 * np.prod(h) for _, h, _ in parts])
        masses = p.mass_kg * volumes / volumes.sum()
        wood = (s.contact.surface_friction, 0.005, 1e-4)
        for (name, half, pos), m in zip(parts, masses):
            self.geom(body, f"pallet_{name}", half, pos=pos, mass=mjcf_values(m), friction=wood, rgba=(0.75, 0.6, 0.4, 1))

        load = s.load
        if load.kind == "carton" and load.carton.lean_deg != 0.0:
            # a body of its own, hinged at its near bottom edge and held there by a stiff servo
            # (the ``carton_lean`` actuator; Physics drives it): a carton that leans on its pallet
            sx, sy, sz = load.carton.size_m
            mass = load.carton.mass_kg
            carton = ET.SubElement(body, "body", name="carton", pos=mjcf_values((-sx / 2, 0.0, 0.0)))
            inertia_pivot = mass * (sx**2 + sz**2) / 3.0
            kp = _LEAN_STIFFNESS
            ET.SubElement(carton, "joint", name="carton_lean", type="hinge", axis="0 1 0", limited="true", range="-0.1 0.1",
                          damping=mjcf_values(2.0 * math.sqrt(kp * inertia_pivot)))
            self.geom(carton, "carton", (sx / 2, sy / 2, sz / 2), pos=(sx / 2, 0, sz / 2), mass=mjcf_values(mass),
                      friction=wood, rgba=(0.8, 0.65, 0.45, 1))
        elif load.kind == "carton":
            sx, sy, sz = load.carton.size_m
            self.geom(body, "carton", (sx / 2, sy / 2, sz / 2), pos=(0, 0, sz / 2), mass=mjcf_values(load.carton.mass_kg),
                      friction=wood, rgba=(0.8, 0.65, 0.45, 1))
        elif load.kind == "cabbage_cage":
            c = load.cage
            sx, sy, sz = c.size_m
            t = c.wall_thickness_m
            walls = [
                ("floor", (sx / 2, sy / 2, t / 2), (0, 0, t / 2)),
                ("wall_xn", (t / 2, sy / 2, sz / 2), (-sx / 2 + t / 2, 0, sz / 2)),
                ("wall_xp", (t / 2, sy / 2, sz / 2), (sx / 2 - t / 2, 0, sz / 2)),
                ("wall_yn", (sx / 2 - t, t / 2, sz / 2), (0, -sy / 2 + t / 2, sz / 2)),
                ("wall_yp", (sx / 2 - t, t / 2, sz / 2), (0, sy / 2 - t / 2, sz / 2)),
            ]
            areas = np.array([8 * np.prod(h) for _, h, _ in walls])
            lf = (s.contact.load_friction, 0.005, 1e-4)
            for (name, half, pos), m in zip(walls, c.mass_kg * areas / areas.sum()):
                self.geom(body, f"cage_{name}", half, pos=pos, mass=mjcf_values(m), friction=lf, rgba=(0.6, 0.6, 0.65, 1))

    def cabbages(self, T_W_pallet: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Free ellipsoids stacked in the cage, layer on layer, every other layer shifted by
        half a cell so that it sits in the hollows below; sizes and yaw seeded."""
        c, s = self.s.load.cage, self.s
        if s.load.kind != "cabbage_cage":
            return np.zeros((0, 7)), np.zeros((0, 3))
        sx, sy, sz = c.size_m
        t = c.wall_thickness_m
        base = np.asarray(c.cabbage_semi_axes_m)
        grow = 1 + c.size_jitter
        gap = 0.003
        cell = 2 * base[:2].max() * grow + gap
        # a shifted layer nests in the hollows of the one below: for balls of the largest
        # radius R on a square grid of pitch `cell`, the centres are sqrt(4R^2 - cell^2/2) apart
        R = base.max() * grow
        dz = math.sqrt(max(4 * R**2 - cell**2 / 2, (2 * base[2] * grow) ** 2 / 4)) + gap
        z0 = t + base[2] * grow + gap / 2
        poses, axes = [], []
        lf = (s.contact.load_friction, 0.005, 1e-4)
        i = layer = 0
        while i < c.cabbages:
            shift = (layer % 2) * cell / 2
            nx = max(int((sx - 2 * t - 2 * shift) // cell), 1)
            ny = max(int((sy - 2 * t - 2 * shift) // cell), 1)
            z = z0 + layer * dz
            if z > sz + base[2]:
                raise ConfigError(["sim.load.cage.cabbages: too many cabbages for the cage"])
            for ix in range(nx):
                for iy in range(ny):
                    if i >= c.cabbages:
                        break
                    x = (ix - (nx - 1) / 2) * cell + self.rng.uniform(-gap / 2, gap / 2)
                    y = (iy - (ny - 1) / 2) * cell + self.rng.uniform(-gap / 2, gap / 2)
                    a = base * (1 + self.rng.uniform(-c.size_jitter, c.size_jitter, size=3))
                    yaw = self.rng.uniform(-math.pi, math.pi)
                    T = T_W_pallet @ se3.translation(x, y, z) @ se3.rot_z(yaw)
                    q = _quat(T)
                    body = ET.SubElement(self.world, "body", name=f"cabbage_{i}", pos=mjcf_values(T[:3, 3]), quat=mjcf_values(q))
                    ET.SubElement(body, "freejoint", name=f"cabbage_{i}")
                    self.geom(body, f"cabbage_{i}", a, kind="ellipsoid", mass=mjcf_values(c.cabbage_mass_kg), friction=lf,
                              rgba=(0.55, 0.8, 0.35, 1))
                    poses.append(np.concatenate([T[:3, 3], q]))
                    axes.append(a)
                    i += 1
            layer += 1
        return np.array(poses), np.array(axes)

    def floor_surface(self) -> SurfaceLayout:
        s, f = self.s.surface, self.s.floor
        sign = -1.0 if s.direction == "up" else 1.0
        pitch = sign * math.radians(f.angle_deg)
        T_W_S = se3.from_rt(se3.rot_y(pitch)[:3, :3], (s.near_edge_x_m, 0.0, f.height_m))
        centre = se3.transform_points(T_W_S, np.array([[f.length_m / 2, 0.0, -f.thickness_m / 2]]))[0]
        self.geom(self.world, "surface", (f.length_m / 2, f.width_m / 2, f.thickness_m / 2), pos=centre,
                  quat=_quat(T_W_S), priority="2", friction=(self.s.contact.surface_friction, 0.005, 1e-4),
                  rgba=(0.55, 0.55, 0.6, 1))
        return SurfaceLayout(kind="floor", direction=s.direction, pitch0=pitch, T_W_S0=T_W_S)

    def bed_surface(self, landing_x: float, pallet_mass: float, pallet_com_P: np.ndarray) -> SurfaceLayout:
        """The truck bed on a hinge below it, leaning with its loads; spring from :func:`bed_spring`."""
        s, b = self.s.surface, self.s.bed
        sign = -1.0 if s.direction == "up" else 1.0
        q_loaded = sign * math.radians(b.angle_with_loads_deg)
        q_pallet = sign * math.radians(b.angle_with_pallet_deg)
        # up: the loads sit on the truck's side of the hinge and tip the near side down
        hinge_x = landing_x - sign * b.hinge_offset_m
        hinge = np.array([hinge_x, 0.0, b.height_m - b.hinge_depth_m])
        hd = b.hinge_depth_m

        def bed_x_of(x_W: float, q: float, z_bed: float) -> float:
            return (x_W - hinge_x - math.sin(q) * z_bed) / math.cos(q)

        near = bed_x_of(s.near_edge_x_m, q_loaded, hd)
        land_loaded = bed_x_of(landing_x, q_loaded, hd)
        land_pallet = bed_x_of(landing_x, q_pallet, hd)
        body = ET.SubElement(self.world, "body", name="bed", pos=mjcf_values(hinge))
        slab_c = np.array([near + b.width_m / 2, 0.0, hd - b.thickness_m / 2])
        load_h = b.load_size_m[2]
        load_cs = [np.array([land_loaded, y, hd + load_h / 2]) for y in b.load_y_m]
        masses = np.array([b.mass_kg] + [b.load_mass_kg] * len(load_cs))
        coms = np.vstack([slab_c] + load_cs)
        cal_mass = b.calibration_mass_kg if b.calibration_mass_kg is not None else pallet_mass
        pallet_com_bed = np.array([land_pallet, 0.0, hd + self.cfg.pallet.height_m]) + pallet_com_P
        k, q_ref = bed_spring(q_loaded, q_pallet, masses, coms, cal_mass, pallet_com_bed)
        ET.SubElement(body, "joint", name="bed", type="hinge", axis="0 1 0", stiffness=mjcf_values(k), springref=mjcf_values(q_ref),
                      range=mjcf_values(-math.radians(b.range_deg), math.radians(b.range_deg)))
        sf = (self.s.contact.surface_friction, 0.005, 1e-4)
        self.geom(body, "surface", (b.width_m / 2, b.length_m / 2, b.thickness_m / 2), pos=slab_c, mass=mjcf_values(b.mass_kg),
                  priority="2", friction=sf, rgba=(0.55, 0.55, 0.6, 1))
        lx, ly, lz = b.load_size_m
        for i, c in enumerate(load_cs):
            self.geom(body, f"bed_load_{i}", (lx / 2, ly / 2, lz / 2), pos=c, mass=mjcf_values(b.load_mass_kg),
                      priority="2", friction=sf, rgba=(0.7, 0.55, 0.4, 1))
        T_bed_S = se3.translation(near, 0.0, hd)
        T_W_S = se3.translation(*hinge) @ se3.rot_y(q_loaded) @ T_bed_S
        return SurfaceLayout(kind="bed", direction=s.direction, pitch0=q_loaded, T_W_S0=T_W_S, bed_q0=q_loaded,
                             bed_T_bed_S=T_bed_S, bed_hinge_W=hinge, stiffness=k, springref=q_ref)

    def actuators(self):
        s = self.s
        g = self.kin.geometry
        act = ET.SubElement(self.root, "actuator")
        d = s.drive
        ET.SubElement(act, "general", name="drive", joint="chassis_x", dyntype="filterexact",
                      dynprm=mjcf_values(d.time_constant_s), gainprm=mjcf_values(d.kv_n_s_per_m), biastype="affine",
                      biasprm=mjcf_values(0, 0, -d.kv_n_s_per_m), forcerange=mjcf_values(-d.max_force_n, d.max_force_n),
                      ctrlrange=mjcf_values(-d.max_speed_m_s, d.max_speed_m_s))
        r = s.reach
        ET.SubElement(act, "general", name="reach", joint="reach", gainprm=mjcf_values(r.kp_n_per_m), biastype="affine",
                      biasprm=mjcf_values(0, -r.kp_n_per_m, -r.kv_n_s_per_m), forcerange=mjcf_values(-r.max_force_n, r.max_force_n),
                      ctrlrange=mjcf_values(g.reach_range))
        li = s.lift
        ET.SubElement(act, "general", name="lift", joint="lift", dyntype="filterexact", dynprm=mjcf_values(li.time_constant_s),
                      gainprm=mjcf_values(li.kp_n_per_m), biastype="affine", biasprm=mjcf_values(0, -li.kp_n_per_m, -li.kv_n_s_per_m),
                      forcerange=mjcf_values(-li.max_push_n, li.max_pull_n), ctrlrange=mjcf_values(g.fork_height_range))
        ti = s.tilt
        ET.SubElement(act, "general", name="tilt", joint="tilt", dyntype="filterexact", dynprm=mjcf_values(ti.time_constant_s),
                      gainprm=mjcf_values(ti.kp_nm_per_rad), biastype="affine",
                      biasprm=mjcf_values(0, -ti.kp_nm_per_rad, -ti.kv_nm_s_per_rad),
                      forcerange=mjcf_values(-ti.max_torque_nm, ti.max_torque_nm), ctrlrange=mjcf_values(g.tilt_range))
        c = self.s.load
        if c.kind == "carton" and c.carton.lean_deg != 0.0:  # the leaning carton's servo (mjcf.pallet)
            ET.SubElement(act, "general", name="carton_lean", joint="carton_lean", gainprm=mjcf_values(_LEAN_STIFFNESS),
                          biastype="affine", biasprm=mjcf_values(0, -_LEAN_STIFFNESS, 0), ctrlrange="-0.1 0.1")
        eq = ET.SubElement(self.root, "equality")
        ET.SubElement(eq, "joint", name="mast_coupling", joint1="inner_mast", joint2="lift",
                      polycoef=mjcf_values(*mast_polycoef(self.kin, 0.0)), solref="0.005 1")
        sen = ET.SubElement(self.root, "sensor")
        for name in ("l", "r"):
            ET.SubElement(sen, "touch", name=f"switch_{name}", site=f"switch_{name}")
