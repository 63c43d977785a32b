"""Where things are when an episode starts: the surface, the truck's joints, the pallet.

Pure numpy (no MuJoCo): the geometry the scene builder writes and the simulator starts
from, the inner-mast coupling's coefficients, and the carried mass.

The world is built as it really is, which may differ from what the controller's config
says (calibration faults, ``sim.faults``): :func:`world_config` is the config with the
true camera mount and inner-mast slopes, :func:`pallet_on_fork` the pallet's true place on
the fork.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..kinematics import ForkState, TruckKinematics, se3

__all__ = [
    "GRAVITY",
    "world_config",
    "pallet_on_fork",
    "SurfaceLayout",
    "SceneLayout",
    "mast_polycoef",
    "pallet_mass_and_com",
    "initial_fork_height",
]

GRAVITY = 9.81


def world_config(cfg: Config) -> Config:
    """``cfg`` with the calibration faults made real: the camera mount pitched down by
    ``camera_pitch_error_deg`` more and moved by ``camera_xyz_error_m`` (inner-mast frame),
    the inner-mast slopes scaled by ``1 + mast_slope_error``. Without faults: ``cfg`` itself."""
    f = cfg.sim.faults
    cfg = _sensor_mounts_as_built(cfg)
    if f.camera_pitch_error_deg == 0.0 and not any(f.camera_xyz_error_m) and f.mast_slope_error == 0.0:
        return cfg
    t = cfg.truck
    mount = t.camera_mount.model_copy(update={
        "pitch_down_deg": t.camera_mount.pitch_down_deg + f.camera_pitch_error_deg,
        "xyz_m": tuple(a + e for a, e in zip(t.camera_mount.xyz_m, f.camera_xyz_error_m)),
    })
    mast = t.mast.model_copy(update={"slopes": tuple(s * (1.0 + f.mast_slope_error) for s in t.mast.slopes)})
    return cfg.model_copy(update={"truck": t.model_copy(update={"camera_mount": mount, "mast": mast})})


def _sensor_mounts_as_built(cfg: Config) -> Config:
    """``cfg`` with each sensor's mount moved by its ``sim.faults.sensors.<name>`` error."""
    errors = {n: e for n, e in cfg.sim.faults.sensors.items() if any(e.xyz_error_m) or any(e.rpy_error_deg)}
    if not errors:
        return cfg
    built = []
    for s in cfg.sensors:
        e = errors.get(s.name)
        if e is not None:
            m = s.mount
            s = s.model_copy(update={"mount": m.model_copy(update={
                "xyz_m": tuple(a + b for a, b in zip(m.xyz_m, e.xyz_error_m)),
                "rpy_deg": tuple(a + b for a, b in zip(m.rpy_deg, e.rpy_error_deg)),
            })})
        built.append(s)
    return cfg.model_copy(update={"sensors": tuple(built)})


def pallet_on_fork(kin: TruckKinematics, cfg: Config) -> np.ndarray:
    """``T_fork_pallet``: where the pallet really sits on the fork: the configured place
    (``pallet.heel_gap_m``, centred) moved by ``sim.faults.pallet_offset_m`` ([dx further out
    along the tines, dy to the left]) and turned by ``sim.faults.pallet_yaw_deg`` about its
    centre."""
    f = cfg.sim.faults
    dx, dy = f.pallet_offset_m
    return se3.translation(dx, dy, 0.0) @ kin.T_fork_pallet @ se3.rot_z(math.radians(f.pallet_yaw_deg))


@dataclass(frozen=True)
class SurfaceLayout:
    """The target surface at the start of an episode.

    ``T_W_S0``: surface frame ``S`` at the start: on the top face at the near edge,
    x along the surface (away from the truck), z its normal. ``pitch0``: its pitch in o
    (negative for ``up``). For a bed, ``bed_q0`` is the hinge angle at the start (the
    equilibrium with its loads), ``bed_T_bed_S`` the surface frame in the bed body and
    ``stiffness``/``springref``/``damping`` the suspension (damping set after compiling).
    """

    kind: str
    direction: str
    pitch0: float
    T_W_S0: np.ndarray
    bed_q0: float = 0.0
    bed_T_bed_S: np.ndarray | None = None
    bed_hinge_W: np.ndarray | None = None
    stiffness: float = 0.0
    springref: float = 0.0

    def height_at(self, x_W: np.ndarray | float) -> np.ndarray | float:
        """Surface height (m) at world x at the start (the plane through ``T_W_S0``)."""
        p = self.T_W_S0[:3, 3]
        n = self.T_W_S0[:3, 2]
        return p[2] - n[0] * (np.asarray(x_W) - p[0]) / n[2]


@dataclass(frozen=True)
class SceneLayout:
    """Geometry decided when the scene was built (all poses in W unless named otherwise)."""

    T_W_o0: np.ndarray  # chassis frame o at the start
    state0: ForkState  # joint values at the start (noise free)
    T_W_pallet0: np.ndarray
    cabbage_poses0: np.ndarray  # (N, 7): position + quaternion (w, x, y, z) in W
    cabbage_semi_axes: np.ndarray  # (N, 3)
    surface: SurfaceLayout
    landing_x_W: float  # x of the pallet's centre at the start (where it will land)
    carried_mass: float  # pallet + load (+ cabbages), kg
    T_fork_pallet0: np.ndarray  # where the pallet really sits on the fork at the start



def mast_polycoef(kin: TruckKinematics, fork_height: float) -> tuple[float, float, float, float, float]:
    """Equality coefficients ``q_inner = c0 + c1 * q_lift`` of the mast segment at ``fork_height``.

    The inner-mast mapping is two straight segments (:class:`MastMapping`); an equality
    constraint is a polynomial, so the environment switches the segment as the fork
    crosses the breakpoint. Both segments agree at the breakpoint, so the switch is smooth.
    """
    m = kin.geometry.mast
    if fork_height < m.breakpoint:
        return (0.0, m.slopes[0], 0.0, 0.0, 0.0)
    return ((m.slopes[0] - m.slopes[1]) * m.breakpoint, m.slopes[1], 0.0, 0.0, 0.0)


def pallet_mass_and_com(cfg: Config) -> tuple[float, np.ndarray]:
    """Mass and centre of mass (pallet frame) of the pallet with its load, from the boxes the
    builder writes; the cage's and the cabbages' heights are estimates (they only tilt the
    lever arm of the bed calibration by ~h sin(4 deg), a few millimetres)."""
    p, s = cfg.pallet, cfg.sim
    masses = [p.mass_kg]
    coms = [np.array([0.0, 0.0, -p.height_m / 2])]  # the decks are alike: about mid-height
    if s.load.kind == "carton":
        masses.append(s.load.carton.mass_kg)
        coms.append(np.array([0.0, 0.0, s.load.carton.size_m[2] / 2]))
    elif s.load.kind == "cabbage_cage":
        c = s.load.cage
        masses.append(c.mass_kg)
        coms.append(np.array([0.0, 0.0, c.size_m[2] * 0.4]))
        masses.append(c.cabbages * c.cabbage_mass_kg)
        coms.append(np.array([0.0, 0.0, c.wall_thickness_m + max(c.cabbage_semi_axes_m) * 2]))
    m = np.array(masses)
    return float(m.sum()), (m[:, None] * np.array(coms)).sum(axis=0) / m.sum()


def initial_fork_height(kin: TruckKinematics, T_fork_pallet: np.ndarray, surface: SurfaceLayout, chassis_x: float,
                        reach: float, tilt: float, clearance: float, pallet_height: float) -> float:
    """Fork height that puts the lowest corner of the bottom of the pallet (at
    ``T_fork_pallet`` on the fork) ``clearance`` above the surface (at the start)."""
    p = kin.pallet
    corners_P = np.array([[sx * p.length / 2, sy * p.width / 2, -pallet_height] for sx in (-1, 1) for sy in (-1, 1)])
    h_ref = 1.0
    state = ForkState(reach=reach, fork_height=h_ref, tilt=tilt, limit_switch=True)
    T_W_P = se3.translation(chassis_x) @ kin.T_o_fork(state) @ T_fork_pallet
    c_W = se3.transform_points(T_W_P, corners_P)
    gap = np.min(c_W[:, 2] - surface.height_at(c_W[:, 0]))
    return float(h_ref + (clearance - gap))
