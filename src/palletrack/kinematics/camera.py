"""Pinhole model of the depth camera (optical frame C: x right, y down, z forward)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

__all__ = ["CameraIntrinsics"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Ideal pinhole intrinsics; depth ``z`` is planar (along the optical axis)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    min_depth: float
    max_depth: float

    @classmethod
    def from_fov(
        cls, width: int, height: int, hfov: float, vfov: float, min_depth: float, max_depth: float
    ) -> "CameraIntrinsics":
        """From the full fields of view (rad) across the image width and height."""
        return cls(
            width=width,
            height=height,
            fx=(width / 2.0) / math.tan(hfov / 2.0),
            fy=(height / 2.0) / math.tan(vfov / 2.0),
            cx=(width - 1) / 2.0,
            cy=(height - 1) / 2.0,
            min_depth=min_depth,
            max_depth=max_depth,
        )

    @cached_property
    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) ray directions through every pixel centre, scaled so that z = 1."""
        u = (np.arange(self.width) - self.cx) / self.fx
        v = (np.arange(self.height) - self.cy) / self.fy
        rays = np.empty((self.height, self.width, 3))
        rays[..., 0] = u[None, :]
        rays[..., 1] = v[:, None]
        rays[..., 2] = 1.0
        rays.setflags(write=False)
        return rays

    def unproject(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) planar depth (0 or NaN = invalid) to an organized (H, W, 3) cloud in C.

        Invalid pixels become NaN points.
        """
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != (self.height, self.width):
            raise ValueError(f"depth image must be {(self.height, self.width)}, got {depth.shape}")
        d = np.where(depth > 0, depth, np.nan)
        return self.pixel_rays * d[..., None]

    def project(self, points_C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel coordinates ``(u, v)`` and depth ``z`` of (N, 3) points in C."""
        z = points_C[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * points_C[:, 0] / z + self.cx
            v = self.fy * points_C[:, 1] / z + self.cy
        return u, v, z

    def pixel_window(self, points_C: np.ndarray, pad: int = 1) -> tuple[int, int, int, int] | None:
        """Pixel rectangle ``(u0, u1, v0, v1)`` (half-open) that holds the projection of the
        convex hull of ``points_C`` (e.g. a box's corners), clipped to the image.

        Points behind the camera make the window the whole image (the hull straddles the
        image plane). Returns ``None`` when the projection misses the image.
        """
        if np.any(points_C[:, 2] <= 1e-6):
            return (0, self.width, 0, self.height)
        u, v, _ = self.project(points_C)
        u0 = max(int(math.floor(u.min())) - pad, 0)
        u1 = min(int(math.ceil(u.max())) + pad + 1, self.width)
        v0 = max(int(math.floor(v.min())) - pad, 0)
        v1 = min(int(math.ceil(v.max())) + pad + 1, self.height)
        if u0 >= u1 or v0 >= v1:
            return None
        return (u0, u1, v0, v1)
