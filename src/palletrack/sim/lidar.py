"""A simulated LiDAR: its beam pattern ray cast into the MuJoCo scene with ``mj_multiRay``.

The LiDAR sits at the site ``sensor_<name>`` (its body frame: x forward, z up) on the body
of the link it is mounted on (:meth:`palletrack.sim.mjcf.MjcfBuilder.sensors`). It sees
what the depth camera sees (geom groups 0 and 1: the scene and the tines, not the truck).
One :meth:`SimLidar.cloud` is one sweep, taken at one instant (no motion skew): (N, 3)
float32 points in the body frame, the beams that returned within range, with Gaussian
range noise and random dropouts.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ..kinematics import LidarPattern
from .camera import GEOMGROUP
from .names import require_id

__all__ = ["SimLidar"]


class SimLidar:
    """Sweeps of ``pattern`` from the site ``site`` of ``model``/``data``."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        pattern: LidarPattern,
        site: str,
        noise_sigma_m: float = 0.0,
        dropout_fraction: float = 0.0,
    ):
        if not (noise_sigma_m >= 0 and 0 <= dropout_fraction < 1):
            raise ValueError("SimLidar: noise_sigma_m >= 0 and 0 <= dropout_fraction < 1")
        self.model, self.data, self.pattern = model, data, pattern
        self.noise_sigma_m, self.dropout_fraction = noise_sigma_m, dropout_fraction
        self._site_id = require_id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        self._dirs = np.ascontiguousarray(pattern.ray_directions)
        n = self._dirs.shape[0]
        self._geomid = np.empty(n, dtype=np.int32)
        self._dist = np.empty(n, dtype=np.float64)

    def T_W_S(self) -> np.ndarray:
        """The LiDAR's body frame in the world, now."""
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[self._site_id].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[self._site_id]
        return T

    def ranges(self) -> np.ndarray:
        """Noise-free range (m) of every beam, beam-major; NaN where it hits nothing."""
        T = self.T_W_S()
        vec = np.ascontiguousarray(self._dirs @ T[:3, :3].T)
        mujoco.mj_multiRay(self.model, self.data, T[:3, 3].copy(), vec.reshape(-1), GEOMGROUP, 1, -1,
                           self._geomid, self._dist, None, vec.shape[0], self.pattern.max_range + 1.0)
        r = self._dist.copy()
        r[self._geomid < 0] = np.nan
        return r

    def cloud(self, rng: np.random.Generator | None) -> np.ndarray:
        """One sweep: (N, 3) float32 points in the body frame (with ``rng``: noisy)."""
        r = self.ranges()
        if rng is not None and self.noise_sigma_m > 0:
            r = r + self.noise_sigma_m * rng.standard_normal(r.shape)
        with np.errstate(invalid="ignore"):
            keep = (r >= self.pattern.min_range) & (r <= self.pattern.max_range)
        if rng is not None and self.dropout_fraction > 0:
            keep &= rng.random(r.shape) >= self.dropout_fraction
        return (self._dirs[keep] * r[keep, None]).astype(np.float32)
