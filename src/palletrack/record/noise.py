"""A depth sensor's per-pixel noise from one frame: planes fitted to small patches, by distance.

:func:`patch_noise` gives what a plane fit sees: the RMS residual along each fully valid
``patch`` x ``patch`` block's normal, median per (Euclidean) distance bin.

:func:`ray_noise` turns that into the quantity the simulator's model has
(``sim.camera``: planar depth z gets Gaussian noise of std ``noise_sigma_m +
noise_sigma_fraction * z``, so each point moves along its ray): for a patch with normal n
and centre ray r (scaled to z = 1), a depth std sigma gives a normal residual of
``sigma * |n . r| * sqrt((N - 3) / N)`` (the plane takes 3 of the N degrees of freedom), and
the recording's 1 mm quantisation adds ``1 mm / sqrt(12)`` in quadrature. Inverting both
gives each patch's depth sigma; the median per planar-depth bin is comparable with
:func:`model_sigma`. Grazing patches (``|n . r_unit| < min_cos``) are left out.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["patch_noise", "ray_noise", "model_sigma", "fit_linear_sigma"]

QUANTUM_M = 1e-3  # 16-bit millimetre depth


def _patches(points: np.ndarray, patch: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fully valid blocks: their centres (M, 3), unit normals (M, 3), RMS residuals (M,)."""
    H, W, _ = points.shape
    h, w = H // patch, W // patch
    n = patch * patch
    blocks = points[: h * patch, : w * patch].reshape(h, patch, w, patch, 3).transpose(0, 2, 1, 3, 4).reshape(-1, n, 3)
    blocks = blocks[np.all(np.isfinite(blocks), axis=(1, 2))].astype(np.float64)
    centre = blocks.mean(axis=1)
    _, s, vt = np.linalg.svd(blocks - centre[:, None, :], full_matrices=False)
    # smallest singular value / sqrt(n) = RMS distance to the best plane; its vector the normal
    return centre, vt[:, -1, :], s[:, -1] / math.sqrt(n)


def _binned(key: np.ndarray, values: dict[str, np.ndarray], bins_m) -> list[dict]:
    out = []
    for lo, hi in zip(bins_m[:-1], bins_m[1:]):
        sel = (key >= lo) & (key < hi)
        if np.any(sel):
            out.append({"lo": lo, "hi": hi, "patches": int(sel.sum()),
                        **{k: float(np.median(v[sel]) * 1e3) for k, v in values.items()}})
    return out


def patch_noise(points: np.ndarray, patch: int = 11, bins_m=(0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5)) -> list[dict]:
    """Per bin of Euclidean distance: ``lo``, ``hi`` (m), ``patches``, ``median_std_mm`` (along the normal)."""
    centre, _, rms = _patches(points, patch)
    return _binned(np.linalg.norm(centre, axis=1), {"median_std_mm": rms}, bins_m)


def ray_noise(points: np.ndarray, patch: int = 11, bins_m=(0.5, 1.0, 1.5, 2.0, 2.5, 3.0), min_cos: float = 0.3,
              quantum_m: float = QUANTUM_M) -> list[dict]:
    """Per bin of planar depth z: ``patches``, ``median_std_mm`` (along the normal) and
    ``depth_sigma_mm`` (the simulator model's sigma that explains it; module doc)."""
    centre, normal, rms = _patches(points, patch)
    n = patch * patch
    ray = centre / centre[:, 2:3]
    cos_unit = np.abs(np.sum(normal * centre, axis=1)) / np.linalg.norm(centre, axis=1)
    keep = cos_unit >= min_cos
    sigma = rms / (np.abs(np.sum(normal * ray, axis=1)) * math.sqrt((n - 3) / n))
    sigma = np.sqrt(np.maximum(sigma**2 - quantum_m**2 / 12.0, 0.0))
    return _binned(centre[keep, 2], {"median_std_mm": rms[keep], "depth_sigma_mm": sigma[keep]}, bins_m)


def model_sigma(camera_sim, z_m) -> np.ndarray:
    """The simulator's depth noise std (m) at planar depth ``z_m`` for a ``sim.camera`` config."""
    return camera_sim.noise_sigma_m + camera_sim.noise_sigma_fraction * np.asarray(z_m, dtype=np.float64)


def fit_linear_sigma(bins: list[dict]) -> tuple[float, float]:
    """``(noise_sigma_m, noise_sigma_fraction)``, both >= 0, least squares in relative
    error over the bins' centres and :func:`ray_noise` sigmas (each bin counts alike)."""
    from scipy.optimize import nnls

    z = np.array([(b["lo"] + b["hi"]) / 2 for b in bins])
    s = np.array([b["depth_sigma_mm"] * 1e-3 for b in bins])
    A = np.stack([np.ones_like(z), z], axis=1) / s[:, None]  # rows scaled: relative residuals
    (a, b), _ = nnls(A, np.ones_like(z))
    return float(a), float(b)
