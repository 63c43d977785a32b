"""Crop, downsample and denoise: from a camera frame to the points registered.

- :func:`crop`: the points inside an :class:`~palletrack.kinematics.OrientedBox`;
  organized clouds are cut to the box's pixel window first;
- :func:`downsample`: a uniform random subset;
- :func:`sample_crop`: both at once in O(n) for organized clouds, with optional edge-aware
  3x3 depth smoothing (:class:`DenoiseParams`) that also drops flying pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kinematics import CameraIntrinsics, OrientedBox
from .inputs import as_points, is_organized_for

__all__ = ["crop", "downsample", "DenoiseParams", "sample_crop"]


def _in_box(candidates: np.ndarray, box_C: OrientedBox) -> np.ndarray:
    """Mask of (N, 3) camera-frame points inside the box and in front of the camera."""
    with np.errstate(invalid="ignore"):
        return box_C.contains(candidates) & (candidates[:, 2] > 0)


def crop(points_C: np.ndarray, box_C: OrientedBox, camera: CameraIntrinsics | None = None) -> np.ndarray:
    """The (N, 3) float64 points inside ``box_C`` (NaN, inf and zero-depth points dropped).

    An organized (H, W, 3) cloud matching ``camera``'s image size is first restricted to the
    pixel window of the box's projection (:meth:`CameraIntrinsics.pixel_window`). An (N, 3)
    cloud, or an organized one without a matching camera, is tested point by point.
    Returns an empty (0, 3) array when the box is out of view.
    """
    as_points(points_C)
    if is_organized_for(points_C, camera):
        window = camera.pixel_window(box_C.corners())
        if window is None:
            return np.empty((0, 3))
        u0, u1, v0, v1 = window
        candidates = points_C[v0:v1, u0:u1].reshape(-1, 3)
    else:
        candidates = points_C.reshape(-1, 3)
    return np.ascontiguousarray(candidates[_in_box(candidates, box_C)], dtype=np.float64)


def downsample(points: np.ndarray, num_points: int, rng: np.random.Generator) -> np.ndarray:
    """A uniform random subset of ``num_points`` rows (all rows, shuffled, if there are fewer)."""
    n = points.shape[0]
    if n <= num_points:
        return points[rng.permutation(n)]
    return points[rng.choice(n, size=num_points, replace=False)]


@dataclass(frozen=True)
class DenoiseParams:
    """Edge-aware 3x3 depth smoothing of an organized cloud, done only at sampled pixels.

    Each sampled pixel's depth becomes the mean of the valid depths in its 3x3
    neighbourhood that lie within ``jump`` (m) of its own; the point slides along its own
    ray. A pixel with fewer than ``min_support`` such depths (itself included) is dropped:
    that removes mixed ("flying") pixels and isolated returns at depth edges.
    """

    jump: float = 0.02
    min_support: int = 5

    def __post_init__(self) -> None:
        if not self.jump > 0 or not 1 <= self.min_support <= 9:
            raise ValueError("DenoiseParams: jump > 0 and 1 <= min_support <= 9")


_OFFSETS_3X3 = np.array([(dv, du) for dv in (-1, 0, 1) for du in (-1, 0, 1)])


def _denoise_pixels(points_C: np.ndarray, ids: np.ndarray, params: DenoiseParams) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed (n, 3) float64 points at flat pixel ids of an organized cloud and the mask
    of those kept."""
    H, W = points_C.shape[:2]
    v = ids // W
    u = ids % W
    neighbours = (
        np.clip(v[None, :] + _OFFSETS_3X3[:, :1], 0, H - 1) * W + np.clip(u[None, :] + _OFFSETS_3X3[:, 1:], 0, W - 1)
    )  # (9, n), the centre in row 4
    z = np.take(points_C.reshape(-1), 3 * neighbours + 2).astype(np.float64)
    z0 = z[4]
    with np.errstate(invalid="ignore"):
        ok = np.abs(z - z0) < params.jump  # False for NaN neighbours (and a NaN centre)
    support = ok.sum(axis=0)
    keep = support >= params.min_support
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(ok, z, 0.0).sum(axis=0) / (support * z0)
    pts = np.take(points_C.reshape(-1, 3), ids, axis=0).astype(np.float64) * scale[:, None]
    return pts, keep


def _first_occurrences(ids: np.ndarray, size: int) -> np.ndarray:
    """``ids`` (values in [0, size)) without repeats, keeping each one's first position."""
    slot = np.empty(size, dtype=np.int64)
    order = np.arange(ids.size)
    slot[ids[::-1]] = order[::-1]  # for repeated ids the earliest position is written last
    return ids[slot[ids] == order]


def sample_crop(
    points_C: np.ndarray,
    box_C: OrientedBox,
    camera: CameraIntrinsics | None,
    num_points: int,
    rng: np.random.Generator,
    denoise: DenoiseParams | None = None,
    oversample: float = 4.0,
) -> np.ndarray:
    """Crop and downsample in one go: up to ``num_points`` uniformly drawn points of the
    box, as (n, 3) float64 (fewer if the box holds fewer).

    For an organized cloud matching ``camera`` the work is proportional to ``num_points``,
    not to the frame: ``oversample * num_points`` random pixels of the box's pixel window
    are tested first, the whole window only if those hold too few points of the box; the
    chosen pixels are then optionally smoothed (``denoise``). Set ``oversample`` to about
    1.3 / (share of the window's pixels that fall in the box). Other clouds fall back to
    :func:`crop` and :func:`downsample` (no smoothing without pixel neighbourhoods).
    """
    return sample_crop_with_share(points_C, box_C, camera, num_points, rng, denoise, oversample)[0]


def sample_crop_with_share(points_C, box_C, camera, num_points, rng, denoise=None, oversample=4.0) -> tuple[np.ndarray, float]:
    """:func:`sample_crop` and the share of tested pixels found in the box (NaN if none
    were tested: an unorganized cloud or a box out of view); the tracker learns its
    ``oversample`` from it."""
    as_points(points_C)
    if not is_organized_for(points_C, camera):
        return downsample(crop(points_C, box_C, camera), num_points, rng), float("nan")
    window = camera.pixel_window(box_C.corners())
    if window is None:
        return np.empty((0, 3)), float("nan")
    u0, u1, v0, v1 = window
    H, W = points_C.shape[:2]
    width = u1 - u0
    num_pixels = width * (v1 - v0)
    rows = points_C.reshape(-1, 3)  # a view for a C-contiguous cloud

    def image_ids(window_ids: np.ndarray) -> np.ndarray:
        return (window_ids // width + v0) * W + (window_ids % width + u0)

    def in_box(ids: np.ndarray) -> np.ndarray:
        return ids[_in_box(np.take(rows, ids, axis=0), box_C)]

    want = num_points if denoise is None else int(math.ceil(1.15 * num_points))
    first = int(math.ceil(oversample * want))
    inside = np.empty(0, dtype=np.int64)
    if first < num_pixels / 4:
        # Draw pixels with replacement (cheap: no permutation of the window) and keep each
        # one's first draw: a uniform random subset, in random order.
        drawn = image_ids(rng.integers(0, num_pixels, size=first))
        inside = in_box(drawn)
        fraction = inside.size / first
        inside = _first_occurrences(inside, H * W)
    if inside.size < want:
        # too few (or a small window): the whole window, in random order
        inside = in_box(image_ids(rng.permutation(num_pixels)))
        fraction = inside.size / num_pixels
    ids = inside[:want]
    if denoise is None:
        return np.take(rows, ids, axis=0).astype(np.float64), fraction
    pts, keep = _denoise_pixels(points_C, ids, denoise)
    return np.ascontiguousarray(pts[keep][:num_points]), fraction
