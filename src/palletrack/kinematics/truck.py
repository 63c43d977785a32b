"""Reach-truck kinematics: where the camera, the fork and the pallet are, from the truck state.

The chain (paper, eq. 1 and 3)::

    T_o_C      = T_o_rch(reach) @ T_rch_inr(fork_height) @ T_inr_C
    T_o_fork   = T_o_rch(reach) @ T_rch_hgt(fork_height) @ T_hgt_tilt(tilt) @ T_tilt_fork
    T_o_pallet = T_o_rch(reach) @ T_rch_hgt(fork_height) @ T_hgt_tilt(tilt) @ T_tilt_pallet

``T_rch_inr`` rises by the inner-mast mapping ``f(fork_height)``: a two-segment
piecewise-linear function (free lift first, then about half of the fork's travel).

Frames: ``o`` on the ground below the chassis origin (x forward, y left, z up); ``rch``
the reach carriage (origin at ground height); ``inr`` the inner mast; ``hgt`` the tilt
hinge on the fork carriage; ``tilt`` the hinge after tilt; ``fork`` the heel of the tines
on their top surface (x along the tines, z normal to their top); ``pallet`` the centre of
the carried pallet's top surface; ``C`` the camera's optical frame.

``fork_height`` is the height above the ground of the tines' top surface at the heel when
the tilt is 0. Positive ``tilt`` rotates the fork about +y: the tips go down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from . import se3
from .box import OrientedBox
from .camera import CameraIntrinsics

__all__ = [
    "ForkState",
    "MastMapping",
    "TruckGeometry",
    "PalletGeometry",
    "TruckKinematics",
    "make_kinematics",
    "make_camera",
    "camera_intrinsics",
    "camera_rotation",
    "sensor_rotation",
]


@dataclass(frozen=True, kw_only=True)
class ForkState:
    """What the truck reports (SI units, radians).

    ``odometry`` is the chassis travel along x of ``o`` since some reference (m, positive
    forward). ``limit_switch`` is True while a load bears on the heel of the fork.
    ``stamp`` is the time the state was received, on the controller's own monotonic clock
    (s); the controller judges staleness by it alone. ``truck_stamp`` is the truck's own
    time of the measurement, on the truck's clock (a diagnostic: the two clocks are not
    compared).
    """

    reach: float
    fork_height: float
    tilt: float
    limit_switch: bool
    odometry: float = 0.0
    stamp: float | None = None
    truck_stamp: float | None = None

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.reach, self.fork_height, self.tilt, self.odometry))


@dataclass(frozen=True)
class MastMapping:
    """Inner-mast rise ``f(h)`` for fork height ``h``: slope ``slopes[0]`` below
    ``breakpoint``, ``slopes[1]`` above it, continuous, ``f(0) = 0``."""

    breakpoint: float
    slopes: tuple[float, float]

    def __call__(self, fork_height: float | np.ndarray) -> float | np.ndarray:
        h = fork_height
        lo = np.minimum(h, self.breakpoint)
        hi = np.maximum(h - self.breakpoint, 0.0)
        out = self.slopes[0] * lo + self.slopes[1] * hi
        return float(out) if np.ndim(out) == 0 else out


@dataclass(frozen=True)
class PalletGeometry:
    length: float  # along the tines
    width: float
    height: float
    deck_thickness: float
    heel_gap: float  # fork heel to the pallet's near face, when carried


@dataclass(frozen=True)
class TruckGeometry:
    reach_base_x: float
    heel_x: float
    tilt_axis_from_heel: tuple[float, float]  # (x, z) in the fork frame
    mast: MastMapping
    T_inr_C: np.ndarray
    reach_range: tuple[float, float]
    fork_height_range: tuple[float, float]
    tilt_range: tuple[float, float]
    tine_length: float
    tine_width: float
    tine_thickness: float
    tine_spacing: float


def sensor_rotation(roll: float, pitch: float, yaw: float, *, optical: bool = False) -> np.ndarray:
    """Rotation of a sensor in the link it is mounted on: its body frame (x forward, y left,
    z up) is ``Rz(yaw) Ry(pitch) Rx(roll)`` (positive ``pitch`` looks down); with
    ``optical`` the optical frame (x right, y down, z along body x) of a camera."""
    R = se3.rot_z(yaw)[:3, :3] @ se3.rot_y(pitch)[:3, :3] @ se3.rot_x(roll)[:3, :3]
    return R @ _R_BODY_OPTICAL if optical else R


_R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: x_C, y_C, z_C in the body


def camera_rotation(pitch_down: float, roll: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    """Rotation of the optical frame C in a z-up, x-forward frame.

    ``pitch_down = 0`` looks along +x (image right = -y, image down = -z); positive
    ``pitch_down`` tilts the view towards the ground; ``yaw`` turns it left about +z,
    ``roll`` spins it about the optical axis.
    """
    return sensor_rotation(roll, pitch_down, yaw, optical=True)


class TruckKinematics:
    """Forward kinematics of the truck, camera and carried pallet. Pure numpy."""

    def __init__(self, geometry: TruckGeometry, pallet: PalletGeometry):
        self.geometry = geometry
        self.pallet = pallet
        g = geometry
        se3.check_transform(g.T_inr_C, "T_inr_C")
        ax, az = g.tilt_axis_from_heel
        self._T_tilt_fork = se3.translation(-ax, 0.0, -az)
        self._T_fork_pallet = se3.translation(pallet.heel_gap + pallet.length / 2.0, 0.0, pallet.deck_thickness)
        self._T_tilt_pallet = self._T_tilt_fork @ self._T_fork_pallet

    # --- constant links --------------------------------------------------------------
    @property
    def T_inr_rgbd(self) -> np.ndarray:
        return self.geometry.T_inr_C.copy()

    T_inr_C = T_inr_rgbd

    @property
    def T_tilt_fork(self) -> np.ndarray:
        return self._T_tilt_fork.copy()

    @property
    def T_fork_pallet(self) -> np.ndarray:
        """The carried pallet's top-surface centre in the fork frame."""
        return self._T_fork_pallet.copy()

    @property
    def T_tilt_pallet(self) -> np.ndarray:
        """The camera's gazing point (pallet top-surface centre) in the tilt frame."""
        return self._T_tilt_pallet.copy()

    # --- joint links -----------------------------------------------------------------
    def mast_height(self, fork_height: float) -> float:
        """Inner-mast rise ``f(fork_height)`` (m)."""
        return self.geometry.mast(fork_height)

    def T_o_rch(self, reach: float) -> np.ndarray:
        return se3.translation(self.geometry.reach_base_x + reach, 0.0, 0.0)

    def T_rch_inr(self, fork_height: float) -> np.ndarray:
        return se3.translation(0.0, 0.0, self.geometry.mast(fork_height))

    def T_rch_hgt(self, fork_height: float) -> np.ndarray:
        ax, az = self.geometry.tilt_axis_from_heel
        return se3.translation(self.geometry.heel_x + ax, 0.0, fork_height + az)

    @staticmethod
    def T_hgt_tilt(tilt: float) -> np.ndarray:
        return se3.rot_y(tilt)

    # --- chains ----------------------------------------------------------------------
    def T_o_rgbd(self, state: ForkState) -> np.ndarray:
        """Camera optical frame in o."""
        return self.T_o_link("inr", state) @ self.geometry.T_inr_C

    T_o_C = T_o_rgbd

    def T_o_tilt(self, state: ForkState) -> np.ndarray:
        return self.T_o_rch(state.reach) @ self.T_rch_hgt(state.fork_height) @ self.T_hgt_tilt(state.tilt)

    def T_o_link(self, link: str, state: ForkState) -> np.ndarray:
        """Pose in o of a link a sensor can be mounted on: ``o`` (the chassis), ``inr`` (the
        inner mast) or ``tilt`` (the fork carriage after the tilt hinge)."""
        if link == "o":
            return np.eye(4)
        if link == "inr":
            return self.T_o_rch(state.reach) @ self.T_rch_inr(state.fork_height)
        if link == "tilt":
            return self.T_o_tilt(state)
        raise ValueError(f"unknown link {link!r}: one of o, inr, tilt")

    def T_o_fork(self, state: ForkState) -> np.ndarray:
        """Fork frame (heel, tines' top surface) in o."""
        return self.T_o_tilt(state) @ self._T_tilt_fork

    def T_o_pallet(self, state: ForkState) -> np.ndarray:
        """Where a pallet carried on the fork has its top-surface centre, in o."""
        return self.T_o_tilt(state) @ self._T_tilt_pallet

    def T_C_fork(self, state: ForkState) -> np.ndarray:
        return se3.invert(self.T_o_rgbd(state)) @ self.T_o_fork(state)

    def T_C_pallet(self, state: ForkState) -> np.ndarray:
        return se3.invert(self.T_o_rgbd(state)) @ self.T_o_pallet(state)

    def tip_x(self, state: ForkState) -> float:
        """x in o of the tines' tips (top surface)."""
        return float((self.T_o_fork(state) @ np.array([self.geometry.tine_length, 0.0, 0.0, 1.0]))[0])

    # --- the pallet's bounding box ---------------------------------------------------
    def pallet_box_fork(self, above_top: float, below_top: float = 0.0, margin: float = 0.0) -> OrientedBox:
        """The pallet's upper region as a box in the fork frame.

        Footprint: the carried pallet's length x width grown by ``margin`` on every side;
        height: from ``below_top`` under the pallet's top surface to ``above_top`` over it.
        """
        p = self.pallet
        if above_top + below_top <= 0:
            raise ValueError("pallet box: above_top + below_top must be > 0")
        x0 = p.heel_gap - margin
        x1 = p.heel_gap + p.length + margin
        z_top = p.deck_thickness
        z0, z1 = z_top - below_top, z_top + above_top
        centre = se3.translation((x0 + x1) / 2.0, 0.0, (z0 + z1) / 2.0)
        half = np.array([(x1 - x0) / 2.0, p.width / 2.0 + margin, (z1 - z0) / 2.0])
        return OrientedBox(centre, half, "fork")

    def pallet_box_C(
        self, state: ForkState, above_top: float, below_top: float = 0.0, margin: float = 0.0
    ) -> OrientedBox:
        """The same box expressed in the camera frame at ``state``."""
        return self.pallet_box_fork(above_top, below_top, margin).expressed_in(self.T_C_fork(state), "C")


def make_camera(cfg) -> CameraIntrinsics:
    """Camera intrinsics from the config tree."""
    return camera_intrinsics(cfg.camera)


def camera_intrinsics(c) -> CameraIntrinsics:
    """Intrinsics from a ``camera:`` section (:class:`palletrack.config.CameraConfig`): the
    fields of view, or a calibrated camera's ``focal_px`` / ``principal_point_px`` where set."""
    intr = CameraIntrinsics.from_fov(
        c.width_px,
        c.height_px,
        math.radians(c.hfov_deg),
        math.radians(c.vfov_deg),
        c.depth_range_m[0],
        c.depth_range_m[1],
    )
    focal = getattr(c, "focal_px", None)
    centre = getattr(c, "principal_point_px", None)
    if focal is not None:
        intr = replace(intr, fx=float(focal[0]), fy=float(focal[1]))
    if centre is not None:
        intr = replace(intr, cx=float(centre[0]), cy=float(centre[1]))
    return intr


def make_kinematics(cfg) -> TruckKinematics:
    """Build :class:`TruckKinematics` from a :class:`palletrack.config.Config`."""
    t = cfg.truck
    m = t.camera_mount
    R_inr_C = camera_rotation(math.radians(m.pitch_down_deg), math.radians(m.roll_deg), math.radians(m.yaw_deg))
    geometry = TruckGeometry(
        reach_base_x=t.reach_base_x_m,
        heel_x=t.heel_x_m,
        tilt_axis_from_heel=tuple(t.tilt_axis_from_heel_m),
        mast=MastMapping(t.mast.breakpoint_m, tuple(t.mast.slopes)),
        T_inr_C=se3.from_rt(R_inr_C, m.xyz_m),
        reach_range=tuple(t.reach_range_m),
        fork_height_range=tuple(t.fork_height_range_m),
        tilt_range=t.tilt_range,
        tine_length=t.tines.length_m,
        tine_width=t.tines.width_m,
        tine_thickness=t.tines.thickness_m,
        tine_spacing=t.tines.spacing_m,
    )
    p = cfg.pallet
    pallet = PalletGeometry(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, p.heel_gap_m)
    return TruckKinematics(geometry, pallet)
