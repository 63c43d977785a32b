"""Kinematics of the reach truck, the camera on its inner mast and the carried pallet.

Pure numpy: no simulator, no files. See :mod:`palletrack.kinematics.se3` for the
transform convention and :mod:`palletrack.kinematics.truck` for the chain.
"""

from . import distortion, se3
from .box import OrientedBox
from .camera import CameraIntrinsics
from .relative import PalletFork, pallet_relative_to_fork
from .sensors import LidarPattern, Sensor, make_sensors, sensor_by_name
from .truck import (
    ForkState,
    MastMapping,
    PalletGeometry,
    TruckGeometry,
    TruckKinematics,
    camera_intrinsics,
    camera_rotation,
    make_camera,
    make_kinematics,
)

__all__ = [
    "se3",
    "distortion",
    "OrientedBox",
    "CameraIntrinsics",
    "PalletFork",
    "pallet_relative_to_fork",
    "ForkState",
    "MastMapping",
    "PalletGeometry",
    "TruckGeometry",
    "TruckKinematics",
    "camera_intrinsics",
    "camera_rotation",
    "make_camera",
    "LidarPattern",
    "Sensor",
    "make_sensors",
    "sensor_by_name",
    "make_kinematics",
]
