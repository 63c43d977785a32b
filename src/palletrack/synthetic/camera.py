"""A synthetic time-of-flight depth camera: numpy ray casting with sensor artefacts.

The camera is a :class:`~palletrack.kinematics.CameraIntrinsics` pinhole (the configured
Azure Kinect NFOV unbinned: 640x576, 75x65 deg) placed at ``T_o_C``, e.g. from
``TruckKinematics.T_o_rgbd(state)``. :meth:`SyntheticDepthCamera.render` returns what the
tracker gets from the real sensor: an organized ``(H, W, 3)`` float32 cloud in the optical
frame C, NaN where a pixel has no valid return.

Artefacts (:class:`DepthNoise`): Gaussian depth noise; a fraction of pixels invalid at
random; mixed ("flying") pixels at depth edges, whose depth lies anywhere between the
foreground and the background (a time-of-flight pixel that sees both); no return beyond the
depth range.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..kinematics import CameraIntrinsics, make_camera, se3
from .scene import Plane, SceneModel

__all__ = ["DepthNoise", "NO_NOISE", "SyntheticDepthCamera", "make_synthetic_camera", "first_hits", "body_hits", "plane_hits"]


@dataclass(frozen=True)
class DepthNoise:
    """Sensor artefacts. ``sigma_m`` + ``sigma_fraction`` * depth: std of the depth noise
    (along the ray); ``invalid_fraction``: pixels dropped at random; ``flying_fraction``:
    share of depth-edge pixels turned into mixed pixels; ``edge_jump_m``: a depth step
    larger than this within a pixel's 3x3 neighbourhood makes it an edge pixel."""

    sigma_m: float = 0.002
    invalid_fraction: float = 0.01
    flying_fraction: float = 0.5
    edge_jump_m: float = 0.03
    sigma_fraction: float = 0.0

    @classmethod
    def like_simulator(cls, cfg) -> "DepthNoise":
        """The simulator's depth camera noise (``sim.camera``: sigma = a + b * depth, random
        dropouts, no mixed pixels)."""
        c = cfg.sim.camera
        return cls(sigma_m=c.noise_sigma_m, sigma_fraction=c.noise_sigma_fraction, invalid_fraction=c.invalid_fraction, flying_fraction=0.0)

    def __post_init__(self) -> None:
        if not (self.sigma_m >= 0 and self.sigma_fraction >= 0 and 0 <= self.invalid_fraction < 1 and 0 <= self.flying_fraction <= 1):
            raise ValueError(f"DepthNoise: invalid parameters {self}")
        if not self.edge_jump_m > 0:
            raise ValueError("DepthNoise: edge_jump_m must be > 0")


NO_NOISE = DepthNoise(sigma_m=0.0, invalid_fraction=0.0, flying_fraction=0.0)


def _slab_depth(origin: np.ndarray, inv_dirs: Sequence[np.ndarray], lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Ray parameter of the entry into the box ``[lo, hi]`` for rays ``origin + t * dirs``
    given the per-axis inverse directions ``inv_dirs`` (inf where a ray misses the box or
    starts inside it)."""
    with np.errstate(invalid="ignore"):
        t_near = None
        t_far = None
        for k in range(3):
            t1 = (lo[k] - origin[k]) * inv_dirs[k]
            t2 = (hi[k] - origin[k]) * inv_dirs[k]
            near = np.minimum(t1, t2)
            far = np.maximum(t1, t2)
            t_near = near if t_near is None else np.maximum(t_near, near)
            t_far = far if t_far is None else np.minimum(t_far, far)
        hit = (t_far >= t_near) & (t_near > 0.0)
    return np.where(hit, t_near, np.inf)


def _sphere_depth(origin: np.ndarray, dirs: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    oc = origin - centre
    a = np.einsum("ij,ij->i", dirs, dirs)
    b = dirs @ oc
    c = oc @ oc - radius * radius
    disc = b * b - a * c
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / a
    return np.where((disc >= 0.0) & (t > 0.0), t, np.inf)


def first_hits(origin: np.ndarray, dirs: np.ndarray, model: SceneModel, best: np.ndarray) -> np.ndarray:
    """``best`` (n,) ray parameters lowered where the rays ``origin + t * dirs`` (given in
    the model's frame) hit one of its primitives first."""
    best = best.copy()
    # Only rays through the model's bounding box can hit it.
    lo, hi = model.bounds()
    with np.errstate(divide="ignore"):
        inv = [1.0 / np.ascontiguousarray(dirs[:, k]) for k in range(3)]
    cand = np.flatnonzero(np.isfinite(_slab_depth(origin, inv, lo - 1e-9, hi + 1e-9)))
    d = dirs[cand]
    inv = [a[cand] for a in inv]
    sub = best[cand]
    for b_lo, b_hi in zip(model.box_lo, model.box_hi):
        sub = np.minimum(sub, _slab_depth(origin, inv, b_lo, b_hi))
    for c, r in zip(model.sphere_centres, model.sphere_radii):
        sub = np.minimum(sub, _sphere_depth(origin, d, c, float(r)))
    best[cand] = sub
    return best


def body_hits(T_o_S: np.ndarray, dirs_S: np.ndarray, model: SceneModel, T_o_body: np.ndarray, best: np.ndarray) -> np.ndarray:
    """``best`` (n,) ray parameters lowered where the rays ``t * dirs_S`` from a sensor at
    ``T_o_S`` hit ``model`` (a rigid body at ``T_o_body``) first (:func:`first_hits` in
    the body's frame)."""
    T_B_S = se3.invert(T_o_body) @ T_o_S
    return first_hits(T_B_S[:3, 3], dirs_S @ T_B_S[:3, :3].T, model, best)


def plane_hits(T_o_S: np.ndarray, dirs_S: np.ndarray, planes: Sequence[Plane], best: np.ndarray) -> np.ndarray:
    """``best`` (n,) ray parameters lowered where the rays ``t * dirs_S`` from a sensor at
    ``T_o_S`` hit one of the planes (within its edge) first."""
    T_S_o = se3.invert(T_o_S)
    for plane in planes:
        n_S = T_S_o[:3, :3] @ plane.normal_o
        p_S = se3.transform_points(T_S_o, plane.point_o[None])[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (n_S @ p_S) / (dirs_S @ n_S)
            hit = (t > 0.0) & (t < best)
            if np.isfinite(plane.x_min_o):
                hit &= (dirs_S @ T_o_S[0, :3]) * t + T_o_S[0, 3] >= plane.x_min_o
        best = np.where(hit, t, best)
    return best


class SyntheticDepthCamera:
    """Ray-casting depth camera. ``rng`` (or ``seed``) drives every artefact."""

    def __init__(
        self,
        camera: CameraIntrinsics,
        noise: DepthNoise = DepthNoise(),
        seed: int | None = 0,
    ):
        self.camera = camera
        self.noise = noise
        self.rng = np.random.default_rng(seed)

    # ------------------------------------------------------------------ geometry
    def clean_depth(
        self,
        T_o_C: np.ndarray,
        model: SceneModel,
        T_o_pallet: np.ndarray,
        planes: Sequence[Plane] = (),
        others: Sequence[tuple[SceneModel, np.ndarray]] = (),
    ) -> np.ndarray:
        """(H, W) planar depth of the first surface along each pixel ray (NaN: no hit).

        ``others``: more rigid bodies, each a model and its pose in o (e.g. a load that has
        moved on the pallet, given separately from a ``model`` of the bare pallet)."""
        cam = self.camera
        se3.check_transform(T_o_C, "T_o_C")
        rays_C = cam.pixel_rays  # z = 1: the ray parameter is the planar depth
        depth = plane_hits(T_o_C, rays_C.reshape(-1, 3), planes, np.full(cam.height * cam.width, np.inf))
        depth = depth.reshape(cam.height, cam.width)
        se3.check_transform(T_o_pallet, "T_o_pallet")
        self._cast(depth, T_o_C, model, T_o_pallet)
        for k, (body, T_o_body) in enumerate(others):
            self._cast(depth, T_o_C, body, se3.check_transform(T_o_body, f"others[{k}] pose"))
        depth[~np.isfinite(depth)] = np.nan
        return depth

    def _cast(self, depth: np.ndarray, T_o_C: np.ndarray, model: SceneModel, T_o_body: np.ndarray) -> None:
        """Lower ``depth`` (H, W, planar, inf = no hit yet) where rays hit ``model`` at ``T_o_body``."""
        cam = self.camera
        rays_C = cam.pixel_rays
        T_pallet_C = se3.invert(T_o_body) @ T_o_C
        lo, hi = model.bounds()
        corners_pallet = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        window = cam.pixel_window(se3.transform_points(se3.invert(T_pallet_C), corners_pallet))
        if window is None:
            return
        u0, u1, v0, v1 = window
        sub = depth[v0:v1, u0:u1].reshape(-1)
        hits = body_hits(T_o_C, rays_C[v0:v1, u0:u1].reshape(-1, 3), model, T_o_body, sub)
        depth[v0:v1, u0:u1] = hits.reshape(v1 - v0, u1 - u0)

    # ------------------------------------------------------------------ artefacts
    def _mixed_pixels(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Replace a share of edge pixels by a random mix of the nearest and farthest
        depth in their 3x3 neighbourhood (pixels next to a no-return become invalid)."""
        H, W = depth.shape
        padded = np.pad(depth, 1, mode="edge")
        d_min = depth.copy()
        d_max = depth.copy()
        has_gap = np.zeros((H, W), dtype=bool)
        for dv in range(3):
            for du in range(3):
                shifted = padded[dv : dv + H, du : du + W]
                np.fmin(d_min, shifted, out=d_min)
                np.fmax(d_max, shifted, out=d_max)
                has_gap |= np.isnan(shifted)
        edge = np.isfinite(depth) & ((d_max - d_min) > self.noise.edge_jump_m)
        pick = edge & (rng.random((H, W)) < self.noise.flying_fraction)
        out = depth.copy()
        w = rng.random(int(pick.sum()))
        out[pick] = d_min[pick] + w * (d_max[pick] - d_min[pick])
        # A valid pixel bordering a no-return pixel (the sky, beyond range) loses its signal.
        drop = np.isfinite(depth) & has_gap & (rng.random((H, W)) < self.noise.flying_fraction)
        out[drop] = np.nan
        return out

    def render(
        self,
        T_o_C: np.ndarray,
        model: SceneModel,
        T_o_pallet: np.ndarray,
        planes: Sequence[Plane] = (),
        rng: np.random.Generator | None = None,
        others: Sequence[tuple[SceneModel, np.ndarray]] = (),
    ) -> np.ndarray:
        """Organized ``(H, W, 3)`` float32 cloud in the optical frame C; NaN = invalid.

        Parameters
        ----------
        T_o_C : (4, 4) camera pose in ``o`` (``TruckKinematics.T_o_rgbd(state)``).
        model : the pallet and its load, in the pallet frame.
        T_o_pallet : (4, 4) ground-truth pallet pose in ``o``.
        planes : the ground and/or the surface the pallet rests on.
        rng : random generator for the artefacts (default: the camera's own).
        others : more rigid bodies, (model, pose in o) each (:meth:`clean_depth`).
        """
        rng = self.rng if rng is None else rng
        cam = self.camera
        nz = self.noise
        depth = self.clean_depth(T_o_C, model, T_o_pallet, planes, others)
        if nz.flying_fraction > 0:
            depth = self._mixed_pixels(depth, rng)
        if nz.sigma_m > 0 or nz.sigma_fraction > 0:
            sigma = nz.sigma_m + nz.sigma_fraction * np.nan_to_num(depth, nan=0.0)
            depth = depth + sigma * rng.standard_normal(size=depth.shape)
        if nz.invalid_fraction > 0:
            depth[rng.random(depth.shape) < nz.invalid_fraction] = np.nan
        with np.errstate(invalid="ignore"):
            depth[(depth < cam.min_depth) | (depth > cam.max_depth)] = np.nan
        return (cam.pixel_rays * depth[..., None]).astype(np.float32)


def make_synthetic_camera(cfg, noise: DepthNoise = DepthNoise(), seed: int | None = 0) -> SyntheticDepthCamera:
    """The configured depth camera (``cfg.camera``) as a synthetic ray caster."""
    return SyntheticDepthCamera(make_camera(cfg), noise, seed)
