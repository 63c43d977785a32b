"""A self-contained synthetic depth camera for tests and benchmarks (no simulator).

Numpy ray casting of axis-aligned boxes and spheres given in the pallet frame (deck boards,
stringers, bottom deck, a carton load, an irregular load of spheres) and a support plane,
seen by the configured depth camera on the inner mast, or by any configured sensor
(:mod:`.sensors`: depth cameras anywhere on the truck, LiDARs). Output: organized ``(H, W, 3)``
float32 clouds in the camera optical frame, NaN for invalid pixels, with depth noise,
random invalid pixels and mixed ("flying") pixels at depth edges.
"""

from .scene import (
    LOADS,
    Plane,
    SceneModel,
    displaced_pallet_pose,
    ground_plane,
    load_model,
    pallet_model,
    support_plane,
)
from .sequence import SyntheticFrame, TrackerTruth, descent_sequence, displaced_case, ground_truth
from .camera import NO_NOISE, DepthNoise, SyntheticDepthCamera, make_synthetic_camera
from .sensors import LidarNoise, SyntheticLidar, bed_edge, make_synthetic_sensor, render_sensors
from .suite import ACCURACY_CORNERS, TALL_LOAD_MODES, accuracy_random_cases, displaced_frame, leaning_load, sensor_clouds, tall_load_descent

__all__ = [
    "LOADS",
    "Plane",
    "SceneModel",
    "pallet_model",
    "load_model",
    "ground_plane",
    "support_plane",
    "displaced_pallet_pose",
    "DepthNoise",
    "NO_NOISE",
    "SyntheticDepthCamera",
    "make_synthetic_camera",
    "TrackerTruth",
    "ground_truth",
    "SyntheticFrame",
    "descent_sequence",
    "displaced_case",
    "ACCURACY_CORNERS",
    "accuracy_random_cases",
    "displaced_frame",
    "TALL_LOAD_MODES",
    "LidarNoise",
    "SyntheticLidar",
    "make_synthetic_sensor",
    "render_sensors",
    "bed_edge",
    "tall_load_descent",
    "sensor_clouds",
    "leaning_load",
]
