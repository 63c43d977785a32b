"""The simulated RGBD camera: noise-free depth from MuJoCo, then Azure-Kinect-like noise.

Two backends give the same planar depth (tested against each other):

- ``renderer``: ``mujoco.Renderer`` depth through OpenGL (EGL works headless, ~10 ms per
  640x576 frame here); the MJCF camera ``rgbd`` carries the same pinhole intrinsics
  (``sensorsize`` + ``focal``) as :class:`~palletrack.kinematics.CameraIntrinsics`;
- ``raycast``: ``mujoco.mj_multiRay`` through every pixel centre (no GL needed, ~30 ms).

``auto`` takes the renderer when a GL context can be made and otherwise ray casts; the
camera keeps why (``fallback_reason``), and every run's record says which backend ran.

Both see geom groups 0 (scene) and 1 (tines) only: the truck's mast, carriage and
backrest are hidden from the camera.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from ..kinematics import CameraIntrinsics
from .gl import platform_note
from .mjcf import GROUP_SCENE, GROUP_TINES
from .names import require_id

__all__ = ["DepthCamera", "available_backend", "GEOMGROUP", "NFOV_HEXAGON", "in_nfov_hexagon"]

#: The Azure Kinect's NFOV unbinned valid region, a hexagon in normalised image coordinates
#: (x, y of the rays scaled to z = 1; y down), vertices in order. Its four slanted edges
#: are the convex hull of the valid pixels of the real recording
#: ``shared/data/real/k4a_recording.mkv`` (undistorted with its factory calibration); the
#: flat top and bottom lie outside the image (y = -1.2, 0.8). Tested in test_record_kinect.py.
NFOV_HEXAGON = ((-0.319, -1.2), (-0.826, -0.104), (-0.233, 0.8), (0.234, 0.8), (0.801, -0.098), (0.311, -1.2))


def in_nfov_hexagon(rays: np.ndarray) -> np.ndarray:
    """Mask of (..., 3) rays (any scale, z > 0) inside :data:`NFOV_HEXAGON`."""
    x, y = rays[..., 0] / rays[..., 2], rays[..., 1] / rays[..., 2]
    inside = np.ones(x.shape, dtype=bool)
    v = np.asarray(NFOV_HEXAGON)
    for (x0, y0), (x1, y1) in zip(v, np.roll(v, -1, axis=0)):
        with np.errstate(invalid="ignore"):
            inside &= (x1 - x0) * (y - y0) - (y1 - y0) * (x - x0) <= 0  # the inner side of each edge
    return inside

_GEOMGROUP = np.zeros(mujoco.mjNGROUP, dtype=np.uint8)
_GEOMGROUP[[GROUP_SCENE, GROUP_TINES]] = 1
#: The geom groups every sensor sees (the scene and the tines; not the truck's own body).
GEOMGROUP = _GEOMGROUP


#: What making a GL context raises when there is none (no EGL/OSMesa library, no device,
#: no display, a bad MUJOCO_GL). A ValueError (e.g. an image larger than the offscreen
#: buffer) is a bug in the scene and is not caught.
_NO_GL = (RuntimeError, ImportError, mujoco.FatalError)


#: Why the first attempt in this process to make a GL context failed (None: not failed).
#: MuJoCo fixes its GL platform at import, so a later attempt cannot succeed, and a second
#: failed GLFW initialization aborts the process (libc++abi: recursive initialization).
_gl_failure: str | None = None


def _open_renderer(model: mujoco.MjModel, width: int, height: int) -> tuple[mujoco.Renderer | None, str | None]:
    """A depth renderer and None, or None and why no GL context could be made."""
    global _gl_failure
    if _gl_failure is not None:
        return None, _gl_failure
    try:
        return mujoco.Renderer(model, height=height, width=width), None
    except _NO_GL as exc:
        _gl_failure = f"no OpenGL context ({platform_note()}): {type(exc).__name__}: {exc}"
        return None, _gl_failure


def available_backend(model: mujoco.MjModel, width: int, height: int) -> tuple[str, str | None]:
    """``("renderer", None)`` if an OpenGL context can be made, else ``("raycast", why)``."""
    r, why = _open_renderer(model, width, height)
    if r is None:
        return "raycast", why
    r.close()
    return "renderer", None


class DepthCamera:
    """Depth images and organized point clouds of the camera ``rgbd`` in the scene.

    Parameters
    ----------
    model, data : the MuJoCo model and its data (poses are read at capture time)
    intrinsics : the camera model shared with the kinematics
    backend : ``"renderer"``, ``"raycast"`` or ``"auto"`` (renderer if GL works)
    noise_sigma_m, noise_sigma_fraction : depth noise sigma = a + b * depth (m)
    invalid_fraction : share of pixels dropped at random
    nfov_mask : pixels outside :data:`NFOV_HEXAGON` are invalid
    raycast_threads : threads sharing the rays of the ``raycast`` backend
    name : the MJCF camera and site (``rgbd``: the mast camera; ``sensor_<name>``: a
        configured sensor, :func:`~palletrack.sim.mjcf.sensor_site`)
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        intrinsics: CameraIntrinsics,
        backend: str = "auto",
        noise_sigma_m: float = 0.0,
        noise_sigma_fraction: float = 0.0,
        invalid_fraction: float = 0.0,
        raycast_threads: int = 1,
        nfov_mask: bool = False,
        name: str = "rgbd",
    ):
        self.model, self.data, self.intrinsics = model, data, intrinsics
        self.noise_sigma_m = noise_sigma_m
        self.noise_sigma_fraction = noise_sigma_fraction
        self.invalid_fraction = invalid_fraction
        if backend not in ("auto", "renderer", "raycast"):
            raise ValueError(f"camera backend must be auto, renderer or raycast, not {backend!r}")
        self.requested_backend = backend
        #: why ``auto`` fell back to ray casting (None: it did not)
        self.fallback_reason: str | None = None
        self._renderer = None
        if backend in ("auto", "renderer"):
            self._renderer, why = _open_renderer(model, intrinsics.width, intrinsics.height)
            if self._renderer is None:
                if backend == "renderer":
                    raise RuntimeError(f"depth renderer unavailable (try backend 'raycast'): {why}")
                self.fallback_reason = why
        self.backend = "renderer" if self._renderer is not None else "raycast"
        self._cam_id = require_id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        self._site_id = require_id(model, mujoco.mjtObj.mjOBJ_SITE, name)
        if self._renderer is not None:
            self._renderer.enable_depth_rendering()
            opt = mujoco.MjvOption()
            opt.geomgroup[:] = _GEOMGROUP
            opt.sitegroup[:] = 0
            opt.jointgroup[:] = 0
            opt.tendongroup[:] = 0
            opt.actuatorgroup[:] = 0
            opt.flexgroup[:] = 0
            opt.skingroup[:] = 0
            self._scene_option = opt
        self._rays_C = np.ascontiguousarray(intrinsics.pixel_rays.reshape(-1, 3))
        self._rays_C32 = intrinsics.pixel_rays.astype(np.float32)
        self._mask = in_nfov_hexagon(intrinsics.pixel_rays) if nfov_mask else None
        n = self._rays_C.shape[0]
        self._geomid = np.empty(n, dtype=np.int32)
        self._dist = np.empty(n, dtype=np.float64)
        self._cutoff = float(intrinsics.max_depth * np.linalg.norm(self._rays_C, axis=1).max() + 1.0)
        # mj_multiRay releases the GIL: split the rays over threads (writes go to disjoint slices)
        self._pool = ThreadPoolExecutor(raycast_threads) if raycast_threads > 1 else None
        self._chunks = [slice(i * n // raycast_threads, (i + 1) * n // raycast_threads) for i in range(raycast_threads)]

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def T_W_C(self) -> np.ndarray:
        """Optical frame C of the camera in the world, now."""
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[self._site_id].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[self._site_id]
        return T

    def depth(self, backend: str | None = None) -> np.ndarray:
        """Noise-free planar depth (H, W) in metres; ``inf`` where a ray hits nothing.

        ``backend`` forces one path (``"raycast"`` always works; ``"renderer"`` needs GL).
        """
        backend = backend or self.backend
        intr = self.intrinsics
        if backend == "renderer":
            if self._renderer is None:
                raise RuntimeError("no depth renderer in this camera (no GL context)")
            self._renderer.update_scene(self.data, camera=self._cam_id, scene_option=self._scene_option)
            z = self._renderer.render().astype(np.float64)
            far = self.model.vis.map.zfar * self.model.stat.extent
            z[z >= 0.999 * far] = np.inf
            return z
        T = self.T_W_C()
        vec = self._rays_C @ T[:3, :3].T
        origin = T[:3, 3].copy()

        def cast(chunk: slice) -> None:
            v = np.ascontiguousarray(vec[chunk])
            geomid, dist = self._geomid[chunk], self._dist[chunk]
            mujoco.mj_multiRay(self.model, self.data, origin, v.reshape(-1), _GEOMGROUP, 1, -1,
                               geomid, dist, None, v.shape[0], self._cutoff)

        if self._pool is None:
            cast(slice(None))
        else:
            list(self._pool.map(cast, self._chunks))
        z = self._dist.copy()
        z[self._geomid < 0] = np.inf
        return z.reshape(intr.height, intr.width)

    def cloud(self, rng: np.random.Generator | None, backend: str | None = None) -> np.ndarray:
        """Organized point cloud (H, W, 3) float32 in the optical frame C, NaN where invalid.

        With ``rng`` the depth gets Gaussian noise along the ray and random dropouts;
        pixels beyond the depth range (or hitting nothing) are invalid in any case.
        """
        intr = self.intrinsics
        z = self.depth(backend)
        valid = (z >= intr.min_depth) & (z <= intr.max_depth)
        if self._mask is not None:
            valid &= self._mask
        z32 = z.astype(np.float32)
        if rng is not None:
            sigma = np.float32(self.noise_sigma_m) + np.float32(self.noise_sigma_fraction) * z32
            with np.errstate(invalid="ignore"):  # inf (hit nothing) stays invalid below
                z32 += sigma * rng.standard_normal(z32.shape, dtype=np.float32)
            if self.invalid_fraction > 0:
                valid &= rng.random(z32.shape, dtype=np.float32) >= self.invalid_fraction
        z32[~valid] = np.nan
        return self._rays_C32 * z32[..., None]
