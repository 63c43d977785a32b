"""Azure Kinect recordings (k4arecord ``.mkv``) without the Azure Kinect SDK.

The depth track (``b16g``, 640x576 NFOV unbinned, uint16 mm) is decoded with PyAV; the
factory calibration is the file's ``calibration.json`` attachment. The depth camera's lens
is Brown–Conrady in OpenCV's rational form (k1..k6, p1, p2;
:mod:`palletrack.kinematics.distortion`): :class:`K4aDepthCamera` builds a per-pixel table
of undistorted rays (planar: z = 1) once by Newton's method in numpy, and a frame is then
``depth x table``.

Calibration facts (``ModelParameters``: cx, cy, fx, fy, k1..k6, codx, cody, **p2, p1**,
normalised to the 1024x1024 sensor, (0, 0) at the top-left pixel's corner; for NFOV
unbinned fx = fxn*1024, cx = cxn*1024 - 192 - 0.5, cy = cyn*1024 - 180 - 0.5) are those
measured in ``shared/NOTES.md``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..kinematics import distortion
from .noise import fit_linear_sigma, model_sigma, patch_noise, ray_noise

__all__ = ["KinectError", "K4aDepthCamera", "DepthFrame", "read_mkv", "patch_noise", "replay_mkv"]

_NFOV_OFFSET = (192, 180)  # NFOV unbinned 640x576 window in the 1024x1024 sensor
_DEPTH_PURPOSE = "CALIBRATION_CameraPurposeDepth"


class KinectError(ValueError):
    """A recording that cannot be read as an Azure Kinect depth recording (one line)."""


@dataclass(frozen=True)
class K4aDepthCamera:
    """The depth camera's intrinsics (pixels, NFOV unbinned) and rational distortion."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k: tuple[float, float, float, float, float, float]  # k1..k6
    p1: float
    p2: float
    metric_radius: float

    @classmethod
    def from_calibration(cls, calibration: dict, width: int = 640, height: int = 576) -> "K4aDepthCamera":
        try:
            cams = calibration["CalibrationInformation"]["Cameras"]
            cam = next(c for c in cams if c["Purpose"] == _DEPTH_PURPOSE)
            p = [float(v) for v in cam["Intrinsics"]["ModelParameters"]]
            radius = float(cam["MetricRadius"])
        except (KeyError, TypeError, StopIteration) as exc:
            raise KinectError(f"calibration has no depth camera entry ({_DEPTH_PURPOSE}): {exc!r}") from exc
        if len(p) != 14:
            raise KinectError(f"depth camera calibration has {len(p)} model parameters, expected 14")
        if (width, height) != (640, 576):
            raise KinectError(f"only NFOV unbinned 640x576 depth is supported, got {width}x{height}")
        cxn, cyn, fxn, fyn, k1, k2, k3, k4, k5, k6, _codx, _cody, p2, p1 = p
        return cls(width, height, fx=fxn * 1024, fy=fyn * 1024, cx=cxn * 1024 - _NFOV_OFFSET[0] - 0.5,
                   cy=cyn * 1024 - _NFOV_OFFSET[1] - 0.5, k=(k1, k2, k3, k4, k5, k6), p1=p1, p2=p2, metric_radius=radius)

    @property
    def coefficients(self) -> tuple[float, ...]:
        """The distortion in OpenCV's order (k1, k2, p1, p2, k3, k4, k5, k6), as
        :mod:`palletrack.kinematics.distortion` takes it."""
        k1, k2, k3, k4, k5, k6 = self.k
        return (k1, k2, self.p1, self.p2, k3, k4, k5, k6)

    @property
    def opencv_dist(self) -> np.ndarray:
        """OpenCV's rational-model vector [k1, k2, p1, p2, k3, k4, k5, k6]."""
        return np.array(self.coefficients)

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted normalised coordinates to pixel coordinates (u, v)."""
        xd, yd = distortion.distort(x, y, self.coefficients)
        return self.fx * xd + self.cx, self.fy * yd + self.cy

    def ray_table(self, iterations: int = 30) -> np.ndarray:
        """(H, W, 3) undistorted rays with z = 1 through every pixel centre (the distortion
        inverted by Newton's method); NaN where the inverse does not converge or the ray
        lies beyond ``metric_radius``."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        xd_t = (u - self.cx) / self.fx
        yd_t = (v - self.cy) / self.fy
        x, y, ex, ey = distortion.undistort_newton(xd_t, yd_t, self.coefficients, iterations)
        with np.errstate(all="ignore"):
            resid_px = np.hypot(ex * self.fx, ey * self.fy)
            ok = (resid_px < 1e-6) & (np.hypot(x, y) <= self.metric_radius)
        rays = np.stack([x, y, np.ones_like(x)], axis=-1)
        rays[~ok] = np.nan
        return rays


@dataclass(frozen=True)
class DepthFrame:
    """One depth frame: ``depth_mm`` (H, W) uint16 (0 invalid), ``stamp`` (s, file time)."""

    depth_mm: np.ndarray
    stamp: float
    index: int

    @property
    def valid_share(self) -> float:
        return float(np.count_nonzero(self.depth_mm) / self.depth_mm.size)

    def points(self, rays: np.ndarray) -> np.ndarray:
        """Organized (H, W, 3) points in the depth camera's optical frame (m), NaN invalid."""
        z = np.where(self.depth_mm > 0, self.depth_mm * 1e-3, np.nan)
        return rays * z[..., None]


def read_mkv(path: Path | str, max_frames: int | None = None) -> tuple[K4aDepthCamera, list[DepthFrame]]:
    """The depth camera and the depth frames of a k4arecord ``.mkv``.

    Raises :class:`KinectError` (one line) for a file that is missing, truncated, corrupted or
    has no DEPTH track / calibration attachment.
    """
    import av

    path = Path(path)
    if not path.is_file():
        raise KinectError(f"{path}: no such file")
    try:
        with av.open(str(path)) as container:
            depth = [s for s in container.streams if s.metadata.get("title") == "DEPTH"]
            if not depth:
                titles = [s.metadata.get("title", "?") for s in container.streams]
                raise KinectError(f"{path}: no DEPTH track (tracks: {', '.join(titles)})")
            attach = [a for a in container.streams.attachments if a.name == "calibration.json"]
            if not attach:
                raise KinectError(f"{path}: no calibration.json attachment")
            try:
                calibration = json.loads(bytes(attach[0].data))
            except (ValueError, UnicodeDecodeError) as exc:
                raise KinectError(f"{path}: calibration.json attachment is not JSON: {exc}") from exc
            stream = depth[0]
            camera = K4aDepthCamera.from_calibration(calibration, stream.codec_context.width, stream.codec_context.height)
            frames = []
            for i, frame in enumerate(container.decode(stream)):
                a = frame.to_ndarray()
                if a.shape != (camera.height, camera.width) or a.dtype != np.uint16:
                    raise KinectError(f"{path}: depth frame {i} is {a.shape} {a.dtype}, expected 576x640 uint16")
                stamp = float(frame.time) if frame.time is not None else math.nan
                frames.append(DepthFrame(np.ascontiguousarray(a), stamp, i))
                if max_frames is not None and len(frames) >= max_frames:
                    break
    except av.FFmpegError as exc:
        raise KinectError(f"{path}: not a readable Matroska recording ({type(exc).__name__}: {exc})") from exc
    if not frames:
        raise KinectError(f"{path}: the DEPTH track holds no decodable frame (truncated?)")
    return camera, frames


def replay_mkv(path: Path | str, out: Path, args) -> int:
    """``palletrack replay file.mkv``: the frames, their unprojection, the noise by distance,
    and the tracker's front end (its start) on each frame at a nominal fork state.

    The recording holds no truck state and no pallet: the tracker is started as if the fork
    stood at the middle of its height range, flat, and says what it found (in a scene
    without a pallet: too few points in the pallet's box, or a reference made of whatever
    lies there). Nothing is tracked; the use is to check the reader and the sensor model.
    """
    from ..config import load_config
    from ..kinematics import ForkState, make_kinematics
    from ..tracking import make_tracker

    try:
        camera, frames = read_mkv(path)
    except KinectError as exc:
        from .replay import ReplayError

        raise ReplayError(str(exc)) from exc
    cfg = load_config(args.config, args.overrides)
    tracker = make_tracker(cfg)
    lo, hi = make_kinematics(cfg).geometry.fork_height_range
    rays = camera.ray_table()
    rows = []
    for f in frames:
        pts = f.points(rays)
        state = ForkState(reach=0.0, fork_height=0.5 * (lo + hi), tilt=0.0, limit_switch=True, stamp=f.stamp)
        try:
            tracker.start(pts.astype(np.float32), state)
            front = f"started: reference of {len(tracker.reference)} points (not a pallet)"
        except ValueError as exc:
            front = f"tracking could not start: {exc}"
        valid = f.depth_mm[f.depth_mm > 0]
        by_depth = ray_noise(pts)
        for b in by_depth:
            b["sim_sigma_mm"] = float(model_sigma(cfg.sim.camera, (b["lo"] + b["hi"]) / 2) * 1e3)
        a, k = fit_linear_sigma(by_depth)
        rows.append({"index": f.index, "stamp_s": f.stamp, "size": [camera.width, camera.height],
                     "valid_share": round(f.valid_share, 4), "depth_min_mm": int(valid.min()),
                     "depth_max_mm": int(valid.max()), "depth_median_mm": float(np.median(valid)),
                     "noise_by_distance": patch_noise(pts), "noise_by_depth": by_depth,
                     "fit": {"noise_sigma_m": a, "noise_sigma_fraction": k}, "tracker": front})
    (out / "kinect.json").write_text(json.dumps({"source": str(path), "camera": camera.__dict__, "frames": rows}, indent=2) + "\n")
    for r in rows:
        print(f"frame {r['index']} t={r['stamp_s']:.3f} s {r['size'][0]}x{r['size'][1]} valid {100 * r['valid_share']:.1f} % "
              f"depth {r['depth_min_mm']}-{r['depth_max_mm']} mm; {r['tracker']}")
        for b in r["noise_by_distance"]:
            print(f"  {b['lo']:.1f}-{b['hi']:.1f} m: median patch std {b['median_std_mm']:.2f} mm ({b['patches']} patches)")
        print("  by planar depth: depth noise sigma (the simulator's quantity) measured vs the config's sim.camera")
        for b in r["noise_by_depth"]:
            print(f"  z {b['lo']:.1f}-{b['hi']:.1f} m: {b['depth_sigma_mm']:.2f} mm measured, {b['sim_sigma_mm']:.2f} mm "
                  f"simulated (x{b['sim_sigma_mm'] / b['depth_sigma_mm']:.1f}; {b['patches']} patches)")
        fit = r["fit"]
        print(f"  fit: sim.camera.noise_sigma_m={fit['noise_sigma_m']:.5f} noise_sigma_fraction={fit['noise_sigma_fraction']:.5f}")
    print(f"wrote {out / 'kinect.json'}")
    return 0
