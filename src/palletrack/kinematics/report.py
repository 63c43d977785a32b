"""Kinematics self-check: does the configured camera see the carried pallet over the lift range?"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import se3
from .truck import ForkState, make_camera, make_kinematics

__all__ = ["KinematicsRow", "KinematicsReport", "kinematics_report"]


@dataclass(frozen=True)
class KinematicsRow:
    fork_height: float
    mast_height: float
    camera_z: float
    pallet_top_z: float
    box_in_image: float  # fraction of the crop box's corners that project inside the image
    box_depth_range: tuple[float, float]
    camera_descent_ratio: float  # d(camera z)/d(fork height) around this height


@dataclass
class KinematicsReport:
    rows: list[KinematicsRow]
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_text(self) -> str:
        head = (
            f"{'fork h [m]':>10} {'mast f(h)':>9} {'camera z':>9} {'pallet top z':>12} "
            f"{'box corners in view':>19} {'box depth [m]':>15} {'dz_cam/dh':>9}"
        )
        lines = ["palletrack kinematics self-check", head]
        for r in self.rows:
            lines.append(
                f"{r.fork_height:10.3f} {r.mast_height:9.3f} {r.camera_z:9.3f} {r.pallet_top_z:12.3f} "
                f"{100 * r.box_in_image:18.0f}% {r.box_depth_range[0]:7.2f}-{r.box_depth_range[1]:<7.2f} "
                f"{r.camera_descent_ratio:9.2f}"
            )
        lines.append("OK" if self.ok else "PROBLEMS:\n  " + "\n  ".join(self.problems))
        return "\n".join(lines)


def kinematics_report(cfg, num_heights: int = 9) -> KinematicsReport:
    kin = make_kinematics(cfg)
    cam = make_camera(cfg)
    lo, hi = cfg.truck.fork_height_range_m
    tc = cfg.tracker
    rows = []
    problems = []
    for h in np.linspace(lo, hi, num_heights):
        s = ForkState(reach=0.0, fork_height=float(h), tilt=0.0, limit_switch=True)
        s2 = ForkState(reach=0.0, fork_height=float(h) + 1e-3, tilt=0.0, limit_switch=True)
        T_o_C = kin.T_o_rgbd(s)
        box_C = kin.pallet_box_C(s, tc.crop_above_top_m, tc.crop_below_top_m, tc.crop_margin_m)
        corners = box_C.corners()
        u, v, z = cam.project(corners)
        inside = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        ratio = (kin.T_o_rgbd(s2)[2, 3] - T_o_C[2, 3]) / 1e-3
        rows.append(
            KinematicsRow(
                fork_height=float(h),
                mast_height=kin.mast_height(float(h)),
                camera_z=float(T_o_C[2, 3]),
                pallet_top_z=float(kin.T_o_pallet(s)[2, 3]),
                box_in_image=float(inside.mean()),
                box_depth_range=(float(z.min()), float(z.max())),
                camera_descent_ratio=float(ratio),
            )
        )
        # The pallet's top surface centre must be in view and within the depth range.
        centre_C = se3.transform_points(kin.T_C_pallet(s), np.zeros((1, 3)))
        cu, cv, cz = cam.project(centre_C)
        if not (0 <= cu[0] < cam.width and 0 <= cv[0] < cam.height and cam.min_depth <= cz[0] <= cam.max_depth):
            problems.append(
                f"fork height {h:.2f} m: pallet centre not in view (u={cu[0]:.0f}, v={cv[0]:.0f}, depth={cz[0]:.2f} m)"
            )
    if not math.isfinite(sum(r.camera_z for r in rows)):
        problems.append("non-finite camera pose")
    return KinematicsReport(rows, problems)
