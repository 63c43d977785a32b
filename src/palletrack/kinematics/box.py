"""Oriented boxes, used to crop the pallet's upper region out of a point cloud."""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np

from .se3 import check_transform

__all__ = ["OrientedBox"]


@dataclass(frozen=True)
class OrientedBox:
    """A box with centre pose ``T_frame_box`` and half extents along its own axes (m).

    ``frame`` names the frame the pose is expressed in (``"fork"``, ``"C"``, ``"o"``).
    """

    T_frame_box: np.ndarray
    half_extents: np.ndarray
    frame: str

    def __post_init__(self) -> None:
        check_transform(self.T_frame_box, f"OrientedBox.T_{self.frame}_box")
        h = np.asarray(self.half_extents, dtype=np.float64).reshape(3)
        if np.any(~np.isfinite(h)) or np.any(h <= 0):
            raise ValueError(f"OrientedBox: half extents must be finite and > 0, got {h}")
        object.__setattr__(self, "half_extents", h)

    def expressed_in(self, T_new_frame: np.ndarray, new_frame: str, *, check: bool = True) -> "OrientedBox":
        """The same box, its pose expressed in another frame: ``T_new_box = T_new_frame @ T_frame_box``.

        ``check=False`` skips validating the product (hot loops, with a ``T_new_frame`` the
        library computed itself)."""
        if check:
            return OrientedBox(T_new_frame @ self.T_frame_box, self.half_extents, new_frame)
        box = object.__new__(OrientedBox)
        for name, value in (("T_frame_box", T_new_frame @ self.T_frame_box), ("half_extents", self.half_extents), ("frame", new_frame)):
            object.__setattr__(box, name, value)
        return box

    def grown(self, margin: float) -> "OrientedBox":
        return OrientedBox(self.T_frame_box, self.half_extents + margin, self.frame)

    def corners(self) -> np.ndarray:
        """(8, 3) corners in ``frame``."""
        signs = np.array(list(product((-1.0, 1.0), repeat=3)))
        local = signs * self.half_extents
        return local @ self.T_frame_box[:3, :3].T + self.T_frame_box[:3, 3]

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of the (N, 3) points (in ``frame``) inside the closed box.

        NaN and inf points are outside. Works in the points' dtype (float32 clouds stay
        float32) and column by column (a reduction over a length-3 axis is slow in numpy):
        this is the crop's inner loop.
        """
        points = np.asarray(points)
        dtype = np.float32 if points.dtype == np.float32 else np.float64
        R = self.T_frame_box[:3, :3].astype(dtype)
        t = self.T_frame_box[:3, 3].astype(dtype)
        h = self.half_extents.astype(dtype)
        d = [points[:, k] - t[k] for k in range(3)]
        inside = np.ones(points.shape[0], dtype=bool)
        with np.errstate(invalid="ignore"):
            for j in range(3):
                local = d[0] * R[0, j] + d[1] * R[1, j] + d[2] * R[2, j]  # (R^T (p - t))_j
                inside &= np.abs(local) <= h[j]
        return inside
