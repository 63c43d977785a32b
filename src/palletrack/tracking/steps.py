"""The tracker's individual steps: crop, downsample, predict, register, extract.

:class:`~palletrack.tracking.PalletTracker` chains them; they are public for those who need
one of them alone (offline analysis, another registration back end, another motion model).
All take explicit arguments and return arrays or small dataclasses; none prints.

Frames (see :mod:`palletrack.kinematics.se3`)
---------------------------------------------
- ``C0``: camera optical frame at ``start``; ``Ct`` (or ``C``): the current frame's.
- ``P0``: the pallet frame at ``start`` (top-surface centre, x along the tines, z up). The
  reference is stored in P0 coordinates, which are the pallet's *material* coordinates: a
  point of the pallet keeps its P0 coordinates wherever the pallet goes.

The pallet is assumed carried rigidly by the fork since ``start``, so the predicted motion
of the reference is ``T_Ct_C0 = T_C_fork(t) @ inv(T_C_fork(0))`` (:func:`predict`), and the
predicted pallet pose is ``T_Ct_pallet = T_C_fork(t) @ T_fork_pallet``. Registration
estimates the pallet pose ``T_Ct_P`` in the current frame; the *correction*
``T_C_correction = T_Ct_P @ inv(T_Ct_P_predicted)`` is the pallet's motion relative to where
the fork would have carried it.

Registration back ends (:class:`RegistrationParams`)
----------------------------------------------------
- **constrained point-to-plane** (``registration_type="PLANE_ICP"`` with ``locked_dofs``,
  the default ``("y", "yaw")``): Gauss-Newton on point-to-plane residuals against the fixed
  reference's normals, solving only for the pallet's free degrees of freedom, expressed in
  the pallet's own frame; nearest neighbours from small_gicp's KD-tree of the reference
  (built once). The locked ones (lateral slide and yaw on the tines, which a view from
  above hardly observes and the fork's motion never causes) stay at the guess.
- **small_gicp 6-DoF** (``locked_dofs=()``, ``"GICP"`` or ``"PLANE_ICP"``):
  ``small_gicp.align`` with the reference's KD-tree and normals/covariances built once;
  GICP estimates the measured frame's covariances each frame.
Both run two stages (a wide correspondence radius to pull in from the guess, then a tight
one) to tight stop criteria.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import small_gicp

from ..kinematics import CameraIntrinsics, OrientedBox, se3

__all__ = [
    "REGISTRATION_TYPES",
    "DOF_NAMES",
    "as_points",
    "finite_points",
    "crop",
    "downsample",
    "DenoiseParams",
    "sample_crop",
    "predict",
    "RegistrationParams",
    "Reference",
    "Registration",
    "build_reference",
    "register",
    "PalletMotion",
    "extract",
    "adjoint",
    "geometric_information",
]

REGISTRATION_TYPES = ("GICP", "PLANE_ICP")
#: Twist order used for every 6x6 information matrix here: rotation about x, y, z of the
#: pallet (roll, pitch, yaw), then translation along x, y, z.
DOF_NAMES = ("roll", "pitch", "yaw", "x", "y", "z")


# ============================================================================= input
def as_points(points_C: np.ndarray, name: str = "points_C") -> np.ndarray:
    """Check that a cloud is (N, 3) or organized (H, W, 3) float32/float64; return it.

    Raises ``TypeError``/``ValueError``: these are the caller's programming errors.
    """
    if not isinstance(points_C, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array, got {type(points_C).__name__}")
    if points_C.dtype not in (np.float32, np.float64):
        raise TypeError(f"{name}: expected float32 or float64, got {points_C.dtype}")
    if points_C.ndim not in (2, 3) or points_C.shape[-1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3) or (H, W, 3), got {points_C.shape}")
    return points_C


def finite_points(points_C: np.ndarray) -> np.ndarray:
    """(N, 3) float64 copy without NaN, inf and zero-depth (z <= 0) points."""
    p = as_points(points_C).reshape(-1, 3)
    keep = np.isfinite(p).all(axis=1) & (p[:, 2] > 0)
    return np.ascontiguousarray(p[keep], dtype=np.float64)


def _organized_for(points_C: np.ndarray, camera: CameraIntrinsics | None) -> bool:
    return camera is not None and points_C.ndim == 3 and points_C.shape[:2] == (camera.height, camera.width)


def _in_box(candidates: np.ndarray, box_C: OrientedBox) -> np.ndarray:
    """Mask of (N, 3) points inside the box with z > 0; NaN/inf points are outside.
    Column-wise (a reduction over a length-3 axis is slow in numpy)."""
    R = box_C.T_frame_box[:3, :3].astype(candidates.dtype)
    t = box_C.T_frame_box[:3, 3].astype(candidates.dtype)
    h = box_C.half_extents.astype(candidates.dtype)
    d = [candidates[:, k] - t[k] for k in range(3)]
    with np.errstate(invalid="ignore"):
        inside = candidates[:, 2] > 0
        for j in range(3):
            local = d[0] * R[0, j] + d[1] * R[1, j] + d[2] * R[2, j]
            inside &= np.abs(local) <= h[j]
    return inside


# ============================================================================= crop
def crop(points_C: np.ndarray, box_C: OrientedBox, camera: CameraIntrinsics | None = None) -> np.ndarray:
    """The (N, 3) float64 points inside ``box_C`` (NaN, inf and zero-depth points dropped).

    An organized (H, W, 3) cloud matching ``camera``'s image size is first restricted to the
    pixel window of the box's projection (:meth:`CameraIntrinsics.pixel_window`). An (N, 3)
    cloud, or an organized one without a matching camera, is tested point by point.
    Returns an empty (0, 3) array when the box is out of view.
    """
    as_points(points_C)
    if _organized_for(points_C, camera):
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
    return _sample_crop(points_C, box_C, camera, num_points, rng, denoise, oversample)[0]


def _sample_crop(points_C, box_C, camera, num_points, rng, denoise, oversample) -> tuple[np.ndarray, float]:
    """:func:`sample_crop` and the share of tested pixels found in the box (NaN if none)."""
    as_points(points_C)
    if not _organized_for(points_C, camera):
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


# ============================================================================= predict
def predict(T_C0_fork: np.ndarray, T_Ct_fork: np.ndarray) -> np.ndarray:
    """``T_Ct_C0``: where the fork carries the reference (given in C0) in the current camera
    frame, from the fork's pose in the camera frame at ``start`` and now.

    Covers the fork's descent, the camera riding the inner mast (about half the fork's
    travel) and tilt changes since ``start``.
    """
    return T_Ct_fork @ se3.invert(T_C0_fork)


# ============================================================================= register
@dataclass(frozen=True)
class RegistrationParams:
    """Registration settings (metres, radians).

    ``locked_dofs``: pallet degrees of freedom held at the guess, named from
    :data:`DOF_NAMES` (only with ``PLANE_ICP``; empty = small_gicp's 6-DoF ``align``).
    ``coarse_max_correspondence`` / ``fine_max_correspondence``: correspondence radius of
    the two stages; ``robust_scale``: Geman-McClure scale of the fine stage and
    ``coarse_num_points``: points used in the coarse stage (0 = all) (constrained solver). ``rotation_epsilon``/``translation_epsilon``: stop when the last update is
    smaller than both; keep them far below the accuracy wanted.
    """

    registration_type: str = "PLANE_ICP"
    locked_dofs: tuple[str, ...] = ("y", "yaw")
    coarse_max_correspondence: float = 0.10
    fine_max_correspondence: float = 0.03
    robust_scale: float = 0.01
    coarse_num_points: int = 1500
    max_iterations: int = 50
    rotation_epsilon: float = math.radians(1e-3)
    translation_epsilon: float = 1e-5
    num_neighbors: int = 20
    num_threads: int = 2

    def __post_init__(self) -> None:
        if self.registration_type not in REGISTRATION_TYPES:
            raise ValueError(f"registration_type must be one of {REGISTRATION_TYPES}, got {self.registration_type!r}")
        unknown = set(self.locked_dofs) - set(DOF_NAMES)
        if unknown:
            raise ValueError(f"locked_dofs: unknown {sorted(unknown)}; choose from {DOF_NAMES}")
        if self.locked_dofs and self.registration_type != "PLANE_ICP":
            raise ValueError("locked_dofs need registration_type PLANE_ICP (the constrained solver is point-to-plane)")
        if len(set(self.locked_dofs)) >= 6:
            raise ValueError("locked_dofs: at least one degree of freedom must stay free")
        if not 0 < self.fine_max_correspondence <= self.coarse_max_correspondence:
            raise ValueError("need 0 < fine_max_correspondence <= coarse_max_correspondence")
        if self.max_iterations < 1 or self.num_neighbors < 5 or self.num_threads < 1 or not self.robust_scale > 0:
            raise ValueError("max_iterations >= 1, num_neighbors >= 5, num_threads >= 1, robust_scale > 0")
        if self.coarse_num_points < 0:
            raise ValueError("coarse_num_points >= 0")
        if not (self.rotation_epsilon > 0 and self.translation_epsilon > 0):
            raise ValueError("stop criteria must be > 0")

    @property
    def free_indices(self) -> np.ndarray:
        return np.array([i for i, n in enumerate(DOF_NAMES) if n not in self.locked_dofs])


@dataclass(frozen=True, eq=False)
class Reference:
    """The pallet as seen at ``start``, built once per descent.

    ``points_P``/``normals_P``: reference points and unit normals in the pallet frame at
    start (P0, the pallet's material coordinates); ``tree``: small_gicp KD-tree over them;
    ``cloud``: the small_gicp cloud with normals and covariances (for ``small_gicp.align``);
    ``T_C0_P``/``T_C0_fork``: pallet and fork pose in the camera frame at start;
    ``information``: :func:`geometric_information` of the reference (6x6, P0).
    """

    points_P: np.ndarray
    normals_P: np.ndarray
    tree: small_gicp.KdTree
    cloud: small_gicp.PointCloud
    T_C0_P: np.ndarray
    T_C0_fork: np.ndarray
    information: np.ndarray

    def __len__(self) -> int:
        return self.points_P.shape[0]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo, hi) of the reference in the pallet frame."""
        return self.points_P.min(axis=0), self.points_P.max(axis=0)


def build_reference(points_C0: np.ndarray, T_C0_P: np.ndarray, T_C0_fork: np.ndarray, params: RegistrationParams) -> Reference:
    """Move the reference points into the pallet frame and build their KD-tree, normals and
    covariances (once per descent)."""
    points_P = np.ascontiguousarray(se3.transform_points(se3.invert(T_C0_P), points_C0))
    cloud = small_gicp.PointCloud(points_P)
    tree = small_gicp.KdTree(cloud, num_threads=params.num_threads)
    small_gicp.estimate_normals_covariances(cloud, tree, num_neighbors=params.num_neighbors, num_threads=params.num_threads)
    normals = np.ascontiguousarray(cloud.normals()[:, :3])
    for a in (points_P, normals):
        a.setflags(write=False)
    return Reference(
        points_P,
        normals,
        tree,
        cloud,
        np.array(T_C0_P, dtype=np.float64),
        np.array(T_C0_fork, dtype=np.float64),
        geometric_information(points_P, normals),
    )


@dataclass(frozen=True, eq=False)
class Registration:
    """Result of registering a measured frame onto the reference.

    ``T_C_P``: estimated pallet pose in the current camera frame. ``information``: 6x6
    Gauss-Newton information at the solution for perturbations in the pallet's own frame,
    twist order :data:`DOF_NAMES` (constrained solver: robust-weighted point-to-plane, in
    "points' worth" per m^2/rad^2; small_gicp: its ``H`` moved into the pallet frame, in its
    own units). ``fitness``: share of measured points within ``fine_max_correspondence`` of
    a reference point; ``inlier_rmse``: RMS point-to-plane distance of those (m).
    ``converged``: the fine stage met the stop criteria within ``max_iterations``.
    """

    T_C_P: np.ndarray
    converged: bool
    iterations: int
    fitness: float
    inlier_rmse: float
    information: np.ndarray
    num_measured: int
    reason: str | None = None


def _so3_exp(w: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if theta < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + (math.sin(theta) / theta) * K + ((1.0 - math.cos(theta)) / theta**2) * (K @ K)


def _point_to_plane_jacobian(p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(m, 6) rows ``[(p x n)^T, n^T]``: derivative of ``n . (exp(xi) p - q)`` at xi = 0."""
    J = np.empty((p.shape[0], 6))
    J[:, 0] = p[:, 1] * n[:, 2] - p[:, 2] * n[:, 1]
    J[:, 1] = p[:, 2] * n[:, 0] - p[:, 0] * n[:, 2]
    J[:, 2] = p[:, 0] * n[:, 1] - p[:, 1] * n[:, 0]
    J[:, 3:] = n
    return J


def _euler_zyx(R: np.ndarray) -> tuple[float, float, float]:
    """(yaw, pitch, roll) with ``R = rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)``; for yaw = 0
    pitch and roll are :func:`se3.pitch` and :func:`se3.roll`."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    return math.atan2(R[1, 0], R[0, 0]), pitch, math.atan2(R[2, 1], R[2, 2])


def _project_onto_free(D: np.ndarray, locked: frozenset[str]) -> np.ndarray:
    """``D = trans(x, y, z) @ rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)`` with the locked
    components set to zero."""
    yaw, pitch, roll = _euler_zyx(D[:3, :3])
    angles = {"yaw": yaw, "pitch": pitch, "roll": roll}
    for name in locked & angles.keys():
        angles[name] = 0.0
    t = [0.0 if name in locked else D[k, 3] for k, name in enumerate(("x", "y", "z"))]
    return se3.translation(*t) @ se3.rot_z(angles["yaw"]) @ se3.rot_y(angles["pitch"]) @ se3.rot_x(angles["roll"])


def _correspondences(reference: Reference, u: np.ndarray, max_corr: float, num_threads: int):
    idx, sq = reference.tree.batch_knn_search(u, 1, num_threads=num_threads)
    idx = idx[:, 0].astype(np.int64)
    ok = (idx >= 0) & (sq[:, 0] <= max_corr * max_corr)
    j = idx[ok]
    n = reference.normals_P[j]
    r = np.einsum("ij,ij->i", u[ok] - reference.points_P[j], n)
    return ok, n, r


def _register_constrained(
    reference: Reference, points_Ct: np.ndarray, T_P_Ct: np.ndarray, T_Pref_Ct: np.ndarray, params: RegistrationParams
) -> Registration:
    """Point-to-plane Gauss-Newton on the free DoFs.

    ``T_P_Ct`` maps measured points into the reference's pallet coordinates; each step is a
    left perturbation in those coordinates (the pallet's own frame) over the free DoFs.
    After each step the pallet's pose relative to the lock reference (``T_Pref_Ct``, the
    fork-carried prediction), ``D = T_Pref_P``, is projected back onto
    ``trans(x, y, z) @ rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)`` with the locked components
    zero, so that successive rotations about different axes cannot build up a locked
    component (rotations do not commute).

    Coarse stage: plain least squares within ``coarse_max_correspondence`` on the first
    ``coarse_num_points`` points (they are in random order), until the step is below 1 mm
    and 0.05 deg. Fine stage: all points within ``fine_max_correspondence``, Geman-McClure
    weights, until the step is below the stop criteria.
    """
    free = params.free_indices
    locked = frozenset(params.locked_dofs)
    num_measured = points_Ct.shape[0]
    T_ref = np.array(T_Pref_Ct, dtype=np.float64)
    T = se3.invert(_project_onto_free(T_ref @ se3.invert(T_P_Ct), locked)) @ T_ref
    iterations = 0
    coarse_points = points_Ct[: params.coarse_num_points] if params.coarse_num_points else points_Ct
    stages = (
        (coarse_points, params.coarse_max_correspondence, False, math.radians(0.05), 1e-3),
        (points_Ct, params.fine_max_correspondence, True, params.rotation_epsilon, params.translation_epsilon),
    )

    def failed(reason: str, fitness: float) -> Registration:
        return Registration(se3.invert(T), False, iterations, fitness, float("nan"), np.zeros((6, 6)), num_measured, reason=reason)

    for pts, max_corr, robust, eps_rot, eps_trans in stages:
        converged = False
        for _ in range(params.max_iterations):
            iterations += 1
            u = pts @ T[:3, :3].T + T[:3, 3]
            ok, n, r = _correspondences(reference, u, max_corr, params.num_threads)
            if r.size < 3 * len(free):
                return failed(f"only {r.size} correspondences within {1000 * max_corr:.0f} mm", float(ok.mean()))
            w = 1.0 / (1.0 + (r / params.robust_scale) ** 2) ** 2 if robust else np.ones_like(r)
            J6 = _point_to_plane_jacobian(u[ok], n)
            J = J6[:, free]
            Jw = J * w[:, None]
            try:
                x = -np.linalg.solve(Jw.T @ J, Jw.T @ r)
            except np.linalg.LinAlgError:
                return failed("singular normal equations", float(ok.mean()))
            xi = np.zeros(6)
            xi[free] = x
            d_rot = float(np.linalg.norm(xi[:3]))
            d_trans = float(np.linalg.norm(xi[3:]))
            if not np.isfinite(d_rot + d_trans):
                return failed("non-finite update", float(ok.mean()))
            step = np.eye(4)
            step[:3, :3] = _so3_exp(xi[:3])
            step[:3, 3] = xi[3:]
            D = _project_onto_free(T_ref @ se3.invert(step @ T), locked)  # T_Pref_P
            T = se3.invert(D) @ T_ref
            if d_rot < eps_rot and d_trans < eps_trans:
                converged = True
                break
    # the fine stage's last linearization: information for all six DoFs, fit quality
    return Registration(
        T_C_P=se3.invert(T),
        converged=converged,
        iterations=iterations,
        fitness=float(ok.mean()),
        inlier_rmse=float(np.sqrt(np.mean(r * r))),
        information=(J6 * w[:, None]).T @ J6,
        num_measured=num_measured,
    )


def _register_small_gicp(reference: Reference, points_Ct: np.ndarray, T_P_Ct: np.ndarray, params: RegistrationParams) -> Registration:
    source = small_gicp.PointCloud(np.ascontiguousarray(points_Ct, dtype=np.float64))
    if params.registration_type == "GICP":
        tree = small_gicp.KdTree(source, num_threads=params.num_threads)
        small_gicp.estimate_covariances(source, tree, num_neighbors=params.num_neighbors, num_threads=params.num_threads)
    T = np.array(T_P_Ct, dtype=np.float64)
    iterations = 0
    converged = True
    result = None
    for max_corr in (params.coarse_max_correspondence, params.fine_max_correspondence):
        result = small_gicp.align(
            reference.cloud,
            source,
            reference.tree,
            init_T_target_source=T,
            registration_type=params.registration_type,
            max_correspondence_distance=max_corr,
            num_threads=params.num_threads,
            max_iterations=params.max_iterations,
            rotation_epsilon=params.rotation_epsilon,
            translation_epsilon=params.translation_epsilon,
        )
        T = np.array(result.T_target_source)
        iterations += int(result.iterations)
        # Of the fine stage. small_gicp's Levenberg-Marquardt also stops, with converged
        # False, when no step lowers the error any more: at the optimum, to rounding (its
        # threaded sums make that vary from run to run). Stopping before the iteration cap
        # counts as converged; running into the cap does not.
        converged = bool(result.converged) or int(result.iterations) < params.max_iterations
    if not np.all(np.isfinite(T)):
        return Registration(T, False, iterations, 0.0, float("nan"), np.zeros((6, 6)), points_Ct.shape[0], reason="non-finite transform")
    u = points_Ct @ T[:3, :3].T + T[:3, 3]
    ok, _, r = _correspondences(reference, u, params.fine_max_correspondence, params.num_threads)
    # small_gicp's H is for right perturbations of T_target_source, i.e. in the source frame
    # (Ct); move it to the pallet frame: xi_Ct = Ad(T_Ct_P) xi_P.
    T_C_P = se3.invert(T)
    Ad = adjoint(T_C_P)
    info = Ad.T @ np.array(result.H) @ Ad
    return Registration(
        T_C_P=T_C_P,
        converged=converged,
        iterations=iterations,
        fitness=float(ok.mean()),
        inlier_rmse=float(np.sqrt(np.mean(r * r))) if r.size else float("nan"),
        information=info,
        num_measured=points_Ct.shape[0],
    )


def register(
    reference: Reference,
    points_Ct: np.ndarray,
    T_C_P_guess: np.ndarray,
    params: RegistrationParams,
    T_C_P_locked: np.ndarray | None = None,
) -> Registration:
    """Register measured points (current camera frame) onto the fixed reference.

    Starts from a guess of the pallet's pose in the current frame ``T_C_P_guess`` (the
    fork-carried prediction ``T_C_fork @ T_fork_pallet``, or the last estimate). With
    ``params.locked_dofs``, the locked components of the pallet's pose relative to
    ``T_C_P_locked`` (default: the guess; the tracker passes the fork-carried prediction)
    stay zero. Returns the estimated pallet pose ``T_C_P`` and quality figures.
    """
    if points_Ct.ndim != 2 or points_Ct.shape[1] != 3 or points_Ct.shape[0] == 0:
        raise ValueError(f"points_Ct: expected a non-empty (N, 3) array, got {points_Ct.shape}")
    T_P_Ct = se3.invert(T_C_P_guess)
    if params.locked_dofs:
        T_Pref_Ct = T_P_Ct if T_C_P_locked is None else se3.invert(T_C_P_locked)
        return _register_constrained(reference, points_Ct, T_P_Ct, T_Pref_Ct, params)
    return _register_small_gicp(reference, points_Ct, T_P_Ct, params)


# ============================================================================= extract
@dataclass(frozen=True)
class PalletMotion:
    """What an estimated pallet pose means for the controller (radians, metres); see
    :func:`extract`."""

    relative_tilt: float
    pallet_tilt_change: float
    height_offset: float
    relative_roll: float
    T_fork_pallet: np.ndarray = field(repr=False)
    T_o_pallet: np.ndarray = field(repr=False)


def extract(
    T_C_correction: np.ndarray,
    T_o_C: np.ndarray,
    T_C_fork: np.ndarray,
    T_fork_pallet: np.ndarray,
    pallet_pitch_start: float,
) -> PalletMotion:
    """Pallet angles and height from a correction in the current camera frame.

    Parameters
    ----------
    T_C_correction : motion in C taking the predicted (fork-carried) pallet onto the measured one.
    T_o_C, T_C_fork : camera pose in o and fork pose in C now.
    T_fork_pallet : the carried pallet's top-surface centre in the fork frame (the gazing point).
    pallet_pitch_start : pitch of the pallet in o at ``start`` (rad).

    ``relative_tilt``/``relative_roll`` are the pitch/roll of the measured pallet in the fork
    frame (the pallet lay flat on the fork at ``start``), ``pallet_tilt_change`` its pitch in
    o minus ``pallet_pitch_start``, ``height_offset`` the rise along z of o of the gazing
    point above where the fork would have carried it.
    """
    T_C_pallet_carried = T_C_fork @ T_fork_pallet
    T_C_pallet = T_C_correction @ T_C_pallet_carried
    T_fork_pallet_measured = se3.invert(T_C_fork) @ T_C_pallet
    T_o_pallet = T_o_C @ T_C_pallet
    T_o_pallet_carried = T_o_C @ T_C_pallet_carried
    return PalletMotion(
        relative_tilt=se3.pitch(T_fork_pallet_measured),
        pallet_tilt_change=se3.pitch(T_o_pallet) - pallet_pitch_start,
        height_offset=float(T_o_pallet[2, 3] - T_o_pallet_carried[2, 3]),
        relative_roll=se3.roll(T_fork_pallet_measured),
        T_fork_pallet=T_fork_pallet_measured,
        T_o_pallet=T_o_pallet,
    )


# ============================================================================= observability
def adjoint(T_a_b: np.ndarray) -> np.ndarray:
    """6x6 adjoint for twists ordered [rotation; translation]: a perturbation ``exp(xi_b)``
    in frame b equals ``exp(Ad @ xi_b)`` in frame a (``T_a_b exp(xi_b) T_b_a``)."""
    R = T_a_b[:3, :3]
    t = T_a_b[:3, 3]
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[3:, :3] = tx @ R
    return Ad


def geometric_information(points_b: np.ndarray, normals_b: np.ndarray) -> np.ndarray:
    """Point-to-plane information ``sum J^T J``, ``J = [(p x n)^T, n^T]`` (6x6, twist order
    :data:`DOF_NAMES`) of surface points with unit normals, both in frame b.

    Its translation block counts "points' worth" of constraint along each axis (a horizontal
    plane of N points gives N along z and 0 along x and y); with independent noise sigma
    along the normals, a degree of freedom's standard deviation is about
    ``sigma * sqrt((info^-1)_ii)`` (rad or m).
    """
    J = _point_to_plane_jacobian(points_b, normals_b)
    return J.T @ J
