"""The ``palletrack_msgs`` message types and the conversions of palletrack's dataclasses.

The ``.msg`` definitions live in ``msgs/`` beside this module (ROS 2 ``.msg`` syntax); they are
registered with a rosbags typestore of ROS 2 Humble, so a bag written with it embeds their
schemas and any ROS 2 reader (``mcap_ros2``, Foxglove, ``ros2 bag``) decodes them.
"""

from __future__ import annotations

import math
from importlib import resources

import numpy as np

__all__ = ["CUSTOM_TYPES", "make_typestore", "stamp_ns", "Messages"]

PACKAGE = "palletrack_msgs"
#: the custom types, in dependency order (TrackingEstimate embeds TruckState)
CUSTOM_TYPES = ("TruckState", "ForkCommand", "Phase", "TrackingEstimate", "SimTruth")


def msg_text(name: str) -> str:
    return resources.files(__package__).joinpath("msgs", f"{name}.msg").read_text()


def make_typestore():
    """A ROS 2 Humble typestore with the ``palletrack_msgs`` types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name in CUSTOM_TYPES:
        types.update(get_types_from_msg(msg_text(name), f"{PACKAGE}/msg/{name}"))
    ts.register(types)
    return ts


def stamp_ns(t: float) -> int:
    """Seconds on the run's clock to integer nanoseconds (the bag's time base)."""
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"a bag stamp must be a finite time >= 0, got {t}")
    return int(round(t * 1e9))


def _f(x) -> float:
    return math.nan if x is None else float(x)


def _mat(T, n: int) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(T, dtype=np.float64).reshape(n))


class Messages:
    """Builds messages of the typestore ``ts`` from palletrack objects (SI units, radians)."""

    def __init__(self, ts):
        self.ts = ts
        T = ts.types
        self._Time = T["builtin_interfaces/msg/Time"]
        self._Header = T["std_msgs/msg/Header"]
        self.T = T

    def header(self, t: float, frame_id: str = ""):
        ns = stamp_ns(t)
        return self._Header(stamp=self._Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id)

    @staticmethod
    def seconds(header) -> float:
        return header.stamp.sec + header.stamp.nanosec * 1e-9

    # --- palletrack_msgs --------------------------------------------------------------
    def truck_state(self, s, t: float | None = None):
        return self.T["palletrack_msgs/msg/TruckState"](
            header=self.header(s.stamp if t is None else t, "o"),
            reach=float(s.reach), fork_height=float(s.fork_height), tilt=float(s.tilt),
            limit_switch=bool(s.limit_switch), odometry=float(s.odometry), truck_stamp=_f(s.truck_stamp),
        )

    def command(self, t: float, c):
        return self.T["palletrack_msgs/msg/ForkCommand"](
            header=self.header(t), lift_velocity=float(c.lift_velocity), tilt_reference=float(c.tilt_reference),
            drive_velocity=float(c.drive_velocity), phase=c.phase.value, halt_reason=c.halt_reason or "",
        )

    def phase(self, t: float, phase: str, halt_reason: str | None, event: str | None):
        return self.T["palletrack_msgs/msg/Phase"](header=self.header(t), phase=phase, halt_reason=halt_reason or "",
                                                   event=event or "")

    def tracker_call(self, stamp: float, call: str, state, prior, est, start_error: str | None):
        nan16 = np.full(16, np.nan)
        common = dict(
            header=self.header(stamp, "camera"), call=call, start_error=start_error or "",
            state=self.truck_state(state, stamp), has_prior=prior is not None,
            prior_t_o_pallet=nan16 if prior is None else _mat(prior, 16),
        )
        if est is None:  # a start
            return self.T["palletrack_msgs/msg/TrackingEstimate"](
                **common, valid=False, reason="", relative_tilt=math.nan, pallet_tilt_change=math.nan,
                height_offset=math.nan, relative_roll=math.nan, t_c_correction=nan16, fitness=math.nan,
                inlier_rmse=math.nan, iterations=0, converged=False, num_reference=0, num_measured=0, elapsed_s=0.0,
                information=np.full(36, np.nan), t_o_pallet=nan16, integrity_ok=False, integrity_score=math.nan,
                integrity_reason="",
            )
        return self.T["palletrack_msgs/msg/TrackingEstimate"](
            **common, valid=bool(est.valid), reason=est.reason or "", relative_tilt=float(est.relative_tilt),
            pallet_tilt_change=float(est.pallet_tilt_change), height_offset=float(est.height_offset),
            relative_roll=float(est.relative_roll), t_c_correction=_mat(est.T_C_correction, 16),
            fitness=float(est.fitness), inlier_rmse=float(est.inlier_rmse), iterations=int(est.iterations),
            converged=bool(est.converged), num_reference=int(est.num_reference), num_measured=int(est.num_measured),
            elapsed_s=float(est.elapsed_s), information=_mat(est.information, 36), t_o_pallet=_mat(est.T_o_pallet, 16),
            integrity_ok=bool(est.integrity.ok), integrity_score=float(est.integrity.score),
            integrity_reason=est.integrity.reason or "",
        )

    def truth(self, g):
        return self.T["palletrack_msgs/msg/SimTruth"](
            header=self.header(g.t, "o"), t_o_pallet=_mat(g.T_o_pallet, 16), t_o_fork=_mat(g.T_o_fork, 16),
            **{k: float(getattr(g, k)) for k in (
                "pallet_pitch", "pallet_roll", "fork_pitch", "fork_roll", "tilt", "fork_height", "reach", "chassis_x",
                "relative_tilt", "relative_roll", "height_offset", "pallet_displacement", "tip_clearance",
                "switch_force", "heel_force", "tip_force", "lift_force", "surface_pitch", "max_penetration")},
            touched_down=bool(g.touched_down), limit_switch=bool(g.limit_switch),
        )

    # --- standard types ---------------------------------------------------------------
    def depth_image(self, t: float, depth: np.ndarray, encoding: str, frame_id: str = "camera"):
        """``depth``: (H, W) uint16 millimetres (16UC1) or float32 metres (32FC1)."""
        depth = np.ascontiguousarray(depth)
        return self.T["sensor_msgs/msg/Image"](
            header=self.header(t, frame_id), height=depth.shape[0], width=depth.shape[1], encoding=encoding,
            is_bigendian=int(depth.dtype.byteorder == ">"), step=depth.shape[1] * depth.itemsize,
            data=depth.view(np.uint8).reshape(-1),
        )

    def camera_info(self, t: float, intr, frame_id: str = "camera", distortion_model: str = "plumb_bob", d=(0.0,) * 5):
        """A pinhole's CameraInfo; ``d``: the distortion coefficients of ``distortion_model``."""
        K = np.array([intr.fx, 0, intr.cx, 0, intr.fy, intr.cy, 0, 0, 1], dtype=np.float64)
        P = np.array([intr.fx, 0, intr.cx, 0, 0, intr.fy, intr.cy, 0, 0, 0, 1, 0], dtype=np.float64)
        RoI = self.T["sensor_msgs/msg/RegionOfInterest"]
        return self.T["sensor_msgs/msg/CameraInfo"](
            header=self.header(t, frame_id), height=intr.height, width=intr.width, distortion_model=distortion_model,
            d=np.asarray(d, dtype=np.float64), k=K, r=np.eye(3).reshape(9), p=P, binning_x=0, binning_y=0,
            roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )

    def transform(self, t: float, parent: str, child: str, T_parent_child: np.ndarray):
        from scipy.spatial.transform import Rotation

        q = Rotation.from_matrix(T_parent_child[:3, :3]).as_quat()  # x, y, z, w
        X = self.T
        return X["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, parent), child_frame_id=child,
            transform=X["geometry_msgs/msg/Transform"](
                translation=X["geometry_msgs/msg/Vector3"](x=float(T_parent_child[0, 3]), y=float(T_parent_child[1, 3]),
                                                           z=float(T_parent_child[2, 3])),
                rotation=X["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
            ),
        )

    def tf(self, transforms: list):
        return self.T["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def points(self, t: float, points: np.ndarray, frame_id: str = "camera"):
        """(N, 3) points as an unorganized xyz float32 PointCloud2."""
        P = self.T["sensor_msgs/msg/PointField"]
        pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
        fields = [P(name=n, offset=4 * i, datatype=P.FLOAT32, count=1) for i, n in enumerate("xyz")]
        return self.T["sensor_msgs/msg/PointCloud2"](
            header=self.header(t, frame_id), height=1, width=pts.shape[0], fields=fields, is_bigendian=False,
            point_step=12, row_step=12 * pts.shape[0], data=pts.view(np.uint8).reshape(-1), is_dense=True,
        )

    def string(self, text: str):
        return self.T["std_msgs/msg/String"](data=text)

