"""Every configured sensor as a synthetic ray caster: depth cameras and LiDARs.

- :class:`SyntheticLidar`: casts a :class:`~palletrack.kinematics.LidarPattern`'s beams
  (unit rays in the LiDAR's body frame) into the scene; returns the (N, 3) float32 points
  of the beams that hit within range, in the body frame, with Gaussian range noise and
  random dropouts (:class:`LidarNoise`).
- :func:`make_synthetic_sensor`: the caster of a :class:`~palletrack.kinematics.Sensor`;
  :func:`render_sensors`: one cloud per sensor for a truck state and a pallet pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..kinematics import ForkState, LidarPattern, Sensor, TruckKinematics, se3
from .camera import DepthNoise, SyntheticDepthCamera, body_hits, plane_hits
from .scene import Plane, SceneModel

__all__ = ["LidarNoise", "SyntheticLidar", "make_synthetic_sensor", "render_sensors", "bed_edge"]


@dataclass(frozen=True)
class LidarNoise:
    """Range noise (std, m) and the share of returns lost at random."""

    sigma_m: float = 0.01
    dropout_fraction: float = 0.0

    def __post_init__(self) -> None:
        if not (self.sigma_m >= 0 and 0 <= self.dropout_fraction < 1):
            raise ValueError(f"LidarNoise: invalid parameters {self}")

    @classmethod
    def of(cls, lidar_cfg) -> "LidarNoise":
        """From a ``sensors[].lidar`` section (:class:`palletrack.config.LidarConfig`)."""
        return cls(lidar_cfg.noise_sigma_m, lidar_cfg.dropout_fraction)


class SyntheticLidar:
    """Ray-casting LiDAR: one sweep of ``pattern`` per :meth:`render`."""

    def __init__(self, pattern: LidarPattern, noise: LidarNoise = LidarNoise(), seed: int | None = 0):
        self.pattern = pattern
        self.noise = noise
        self.rng = np.random.default_rng(seed)

    def ranges(
        self,
        T_o_S: np.ndarray,
        model: SceneModel,
        T_o_pallet: np.ndarray,
        planes: Sequence[Plane] = (),
        others: Sequence[tuple[SceneModel, np.ndarray]] = (),
    ) -> np.ndarray:
        """Noise-free range (m) of every beam (NaN: no hit), beam-major."""
        se3.check_transform(T_o_S, "T_o_S")
        dirs = self.pattern.ray_directions
        r = plane_hits(T_o_S, dirs, planes, np.full(dirs.shape[0], np.inf))
        for body, T_o_body in [(model, T_o_pallet), *others]:
            r = body_hits(T_o_S, dirs, body, se3.check_transform(T_o_body, "body pose"), r)
        r[~np.isfinite(r)] = np.nan
        return r

    def render(
        self,
        T_o_S: np.ndarray,
        model: SceneModel,
        T_o_pallet: np.ndarray,
        planes: Sequence[Plane] = (),
        rng: np.random.Generator | None = None,
        others: Sequence[tuple[SceneModel, np.ndarray]] = (),
    ) -> np.ndarray:
        """(N, 3) float32 points of one sweep in the LiDAR's body frame (returns only)."""
        rng = self.rng if rng is None else rng
        r = self.ranges(T_o_S, model, T_o_pallet, planes, others)
        if self.noise.sigma_m > 0:
            r = r + self.noise.sigma_m * rng.standard_normal(r.shape)
        keep = np.isfinite(r) & (r >= self.pattern.min_range) & (r <= self.pattern.max_range)
        if self.noise.dropout_fraction > 0:
            keep &= rng.random(r.shape) >= self.noise.dropout_fraction
        return (self.pattern.ray_directions[keep] * r[keep, None]).astype(np.float32)


def make_synthetic_sensor(
    sensor: Sensor, noise: DepthNoise | LidarNoise | None = None, seed: int | None = 0
) -> SyntheticDepthCamera | SyntheticLidar:
    """The ray caster of a sensor (``noise``: its kind's default when None)."""
    if sensor.camera is not None:
        return SyntheticDepthCamera(sensor.camera, DepthNoise() if noise is None else noise, seed)
    return SyntheticLidar(sensor.lidar, LidarNoise() if noise is None else noise, seed)


def render_sensors(
    casters: dict[str, SyntheticDepthCamera | SyntheticLidar],
    sensors: Sequence[Sensor],
    kin: TruckKinematics,
    state: ForkState,
    model: SceneModel,
    T_o_pallet: np.ndarray,
    planes: Sequence[Plane] = (),
    others: Sequence[tuple[SceneModel, np.ndarray]] = (),
) -> dict[str, np.ndarray]:
    """One cloud per sensor (by name) seen at ``state`` through its own chain (``others``:
    more bodies, (model, pose in o) each)."""
    return {s.name: casters[s.name].render(s.T_o_S(kin, state), model, T_o_pallet, planes, others=others) for s in sensors}


def bed_edge(plane: Plane, x_min_o: float) -> Plane:
    """The same plane ending at ``x_min_o`` (x in o): a bed's near edge."""
    return Plane(plane.point_o, plane.normal_o, x_min_o)
