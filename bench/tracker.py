"""Benchmark: PalletTracker.update() on full 640x576 synthetic frames, against two variants.

Frames: a scripted descent (``palletrack.synthetic.descent_sequence``) of the carton-loaded
pallet seen by the synthetic Azure Kinect (NFOV unbinned, 368,640 pixels, sigma 2 mm,
1% invalid pixels, mixed pixels at edges), at camera rate (30 Hz, 50 mm/s): carried,
landing on a -3 deg surface, tipping onto it, resting while the fork goes on down.

Per thread count (1 and 2), each variant runs the whole descent in turn, the order flipped
every pass (``--passes``, default 4) so that load from other processes is shared:

- ``tracker``: ``PalletTracker.update`` as configured (the reference's KD-tree and normals
  built once at ``start``; constrained point-to-plane on small_gicp's KD-tree; adaptive
  crop and integrity checks on);
- ``no-checks``: the same with the integrity checks off (``tracker.integrity_checks:
  false``), to show what they cost;
- ``open3d``: the same pipeline (same crop, sampling, prediction, extraction) with Open3D's
  point-to-plane ICP (6-DoF, two stages, run to convergence) onto the same fixed reference
  and its normals; Open3D builds the target's KD-tree inside every ``registration_icp``;
- ``mast-multi`` and ``two-sensor`` (issue 14, part 2): the
  :class:`~palletrack.tracking.MultiSensorTracker` on the mast camera alone and on the mast
  camera plus a depth camera on the chassis (mount ``o``, right of the pallet, looking up at
  its front; same intrinsics and noise), both rendered with the surface ending at the
  pallet's near face (a bed's edge) so that the chassis camera sees the pallet; what the
  second sensor costs is ``two-sensor`` against ``mast-multi`` (same code, one sensor less);
  ``guard`` is the mast camera plus a depth camera high on the chassis at the pallet's side
  (``configs/mast-guard.yaml``: it sees the deck beside the load, so the load check runs at
  every frame) and ``guard-no-load`` the same with the load check off (``tracker.load_check:
  false``: no second fit of the pallet's own surfaces), to show what that check costs;
- ``naive``: the same pipeline and solver, but every frame's 40k-point crop is the ICP
  target: its KD-tree and normals are rebuilt every frame and the 7000-point reference is
  registered onto it.

Prints latency (median, p95, Hz) and accuracy (worst relative-tilt and height-offset error
over the sequence) per variant and thread count, and the ratios; the last line is JSON.
Open3D is optional (``make bench-deps``); without it the ``open3d`` figures are null.

OpenMP threads wait passively here (``OMP_WAIT_POLICY=PASSIVE`` unless set otherwise): on a
2-core machine shared with a simulator, spinning workers steal the core the other work
needs (README, "Tracker"). Set ``OMP_WAIT_POLICY=ACTIVE`` to measure the other way.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before the OpenMP runtime loads

import argparse
import json
import math
import platform
import sys
import time

from pathlib import Path

import numpy as np
import yaml

import palletrack

from palletrack.config import load_config
from palletrack.kinematics import make_camera, make_kinematics, make_sensors, se3
from palletrack.synthetic import DepthNoise, descent_sequence, make_synthetic_camera, make_synthetic_sensor, pallet_model, sensor_clouds
from palletrack.tracking import IntegrityParams, MultiSensorTracker, PalletLayerParams, PalletTracker, SensorFrame, tracker_kwargs

#: the bench's second sensors, from the presets: a depth camera low on the chassis at the
#: pallet's front (configs/two-sensors.yaml), one high on the chassis at its side (mast-guard.yaml)
_PRESETS = Path(palletrack.__file__).resolve().parent / "configs"
MAST, CHASSIS = yaml.safe_load((_PRESETS / "two-sensors.yaml").read_text())["sensors"]
GUARD = yaml.safe_load((_PRESETS / "mast-guard.yaml").read_text())["sensors"][1]
from palletrack.tracking.steps import build_reference, extract, register, sample_crop


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def load_average() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def import_open3d():
    try:
        import open3d as o3d  # noqa: F401
    except (ImportError, OSError) as exc:  # OSError: a shared library (libusb-1.0-0) is missing
        return None, f"{type(exc).__name__}: {exc}"
    return o3d, None


class Variant:
    """The tracker's pipeline with the registration swapped (for the comparisons)."""

    def __init__(self, tracker: PalletTracker):
        self.t = tracker  # borrowed for its settings, crop box and kinematics

    def start(self, points_C, state):
        self.t.start(points_C, state)  # the same reference (crop, sampling, KD-tree, normals)
        self.last = None
        self.rng = np.random.default_rng(self.t.seed + 1)
        self.pitch0 = se3.pitch(self.t.kinematics.T_o_pallet(state))

    def crop(self, points_C, T_C_P_guess, num_points):
        box = self.t.track_box_C(T_C_P_guess)
        return sample_crop(points_C, box, self.t.camera, num_points, self.rng, self.t.crop_settings.denoise, 4.0)

    def update(self, points_C, state):
        kin = self.t.kinematics
        T_C_fork = kin.T_C_fork(state)
        T_C_P_pred = T_C_fork @ kin.T_fork_pallet
        guess = T_C_fork @ self.last if self.last is not None else T_C_P_pred
        T_C_P = self.register(points_C, guess)
        self.last = se3.invert(T_C_fork) @ T_C_P
        return extract(T_C_P @ se3.invert(T_C_P_pred), kin.T_o_rgbd(state), T_C_fork, kin.T_fork_pallet, self.pitch0)


class Open3DVariant(Variant):
    def __init__(self, tracker, o3d):
        super().__init__(tracker)
        self.o3d = o3d
        reg = o3d.pipelines.registration
        self.estimation = reg.TransformationEstimationPointToPlane()
        p = tracker.registration
        # Open3D stops on relative changes of fitness and RMSE, not on the step: 1e-6 stops
        # within about 2e-4 deg of where 50 iterations end up (1e-9 never triggers: it
        # would always run max_iteration).
        self.criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=p.max_iterations)

    def start(self, points_C, state):
        super().start(points_C, state)
        ref = self.t.reference
        self.target = self.o3d.geometry.PointCloud(self.o3d.utility.Vector3dVector(np.array(ref.points_P)))
        self.target.normals = self.o3d.utility.Vector3dVector(np.array(ref.normals_P))  # built once, as ours

    def register(self, points_C, guess):
        o3d = self.o3d
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.crop(points_C, guess, self.t.num_measured_points)))
        T = se3.invert(guess)  # T_target_source = T_P_C
        p = self.t.registration
        for max_corr in (p.coarse_max_correspondence, p.fine_max_correspondence):
            T = o3d.pipelines.registration.registration_icp(src, self.target, max_corr, T, self.estimation, self.criteria).transformation
        return se3.invert(np.asarray(T))


class NaiveVariant(Variant):
    """Register the fixed reference onto each frame's 40k-point crop, whose KD-tree and
    normals are rebuilt every frame; same constrained solver (y and yaw locked to the
    fork-carried prediction), same stages and stop criteria.

    The frame's crop is expressed in the predicted pallet frame Pp and the reference in its
    material frame P0, so the solver estimates D = T_Pp_P0, the pallet's pose relative to
    the prediction (its locks then act on the inverse, to second order the same)."""

    def register(self, points_C, guess):
        kin, p = self.t.kinematics, self.t.registration
        T_C_Pp = kin.T_C_fork(self._state) @ kin.T_fork_pallet
        target = build_reference(self.crop(points_C, guess, 40000), T_C_Pp, T_C_Pp, p)  # tree + normals, every frame
        D_guess = se3.invert(T_C_Pp) @ guess
        reg = register(target, np.asarray(self.t.reference.points_P), se3.invert(D_guess), p, T_C_P_locked=np.eye(4))
        return T_C_Pp @ se3.invert(reg.T_C_P)

    def update(self, points_C, state):
        self._state = state
        return super().update(points_C, state)


class MultiVariant:
    """A :class:`MultiSensorTracker` on pre-rendered clouds of its sensors (``clouds[k]``:
    name -> cloud of frame k), driven like the others: ``start`` on frame 0, then
    ``update`` on the frames in order (the points given are ignored)."""

    def __init__(self, tracker: MultiSensorTracker, clouds: list[dict], names: list[str]):
        self.t, self.clouds, self.names = tracker, clouds, names

    def _frames(self, state):
        return [SensorFrame(n, self.clouds[self.k][n], state) for n in self.names]

    def start(self, points_C, state):
        self.k = 0
        self.t.start_frames(self._frames(state))

    def update(self, points_C, state):
        self.k += 1
        return self.t.update_frames(self._frames(state))


def stats(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)), "hz": float(1000.0 / np.median(a))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=61, help="frames in the descent (30 Hz)")
    ap.add_argument("--passes", type=int, default=4, help="passes over the frames per thread count")
    ap.add_argument("--no-open3d", action="store_true", help="skip the Open3D comparison even if it is installed")
    args = ap.parse_args(argv)

    cfg = load_config()
    kin = make_kinematics(cfg)
    p = cfg.pallet
    model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="carton")
    cam = make_synthetic_camera(cfg, DepthNoise(sigma_m=0.002), seed=1)
    speed, rate = 0.05, 30.0
    descent = (args.frames - 1) * speed / rate
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}, load average {load_average()}")
    print(f"rendering {args.frames} frames of 640x576 ({640 * 576:,} pixels) ...", flush=True)
    t = time.perf_counter()
    frames = list(descent_sequence(kin, cam, model, p.height_m, start_height=1.2, descent=descent, speed=speed, rate_hz=rate,
                                   landing_fraction=0.2, settle_descent=0.06, surface_pitch=math.radians(-3.0)))
    print(f"  {time.perf_counter() - t:.1f} s; final height offset {1000 * frames[-1].truth.height_offset:.0f} mm, "
          f"relative tilt {math.degrees(frames[-1].truth.relative_tilt):+.2f} deg")
    assert frames[0].points_C.shape == (576, 640, 3)

    multi_cfg = load_config(overrides={"sensors": [MAST, CHASSIS, GUARD]})
    sensors = make_sensors(multi_cfg)
    casters = {sn.name: make_synthetic_sensor(sn, DepthNoise(sigma_m=0.002), seed=k + 5) for k, sn in enumerate(sensors)}
    t = time.perf_counter()
    clouds = sensor_clouds(kin, sensors, casters, model, frames)
    print(f"  mast, chassis and guard cameras, the surface ending at the pallet's near face: {time.perf_counter() - t:.1f} s")

    o3d, o3d_error = (None, "skipped with --no-open3d") if args.no_open3d else import_open3d()
    if o3d is None:
        print(f"open3d not available ({o3d_error}); run `make bench-deps` for the Open3D comparison")

    results: dict[str, dict] = {}
    for threads in (1, 2):
        c = load_config(overrides=[f"tracker.num_threads={threads}"])
        kwargs = tracker_kwargs(c)
        make = lambda **changes: PalletTracker(kin, make_camera(c), **{**kwargs, **changes})
        variants = {"tracker": make(), "no-checks": make(integrity=IntegrityParams(enabled=False)), "naive": NaiveVariant(make())}
        multi = lambda names, **more: MultiVariant(
            MultiSensorTracker(kin, [sn for n in names for sn in sensors if sn.name == n], **kwargs, **more), clouds, names)
        variants["mast-multi"] = multi(["mast"])
        variants["two-sensor"] = multi(["mast", "chassis"])
        variants["guard"] = multi(["mast", "guard"])
        variants["guard-no-load"] = multi(["mast", "guard"], pallet_layer=PalletLayerParams(enabled=False))
        if o3d is not None:
            o3d.utility.set_max_threads(threads)
            variants["open3d"] = Open3DVariant(make(), o3d)
        times = {k: [] for k in variants}
        errs = {k: [] for k in variants}
        invalid = {k: 0 for k in variants}
        order = list(variants)
        for k in range(args.passes):
            # each variant runs the whole descent in turn (its caches warm, as in service);
            # the order flips every pass so that drifting load from other processes is shared
            for name in order if k % 2 == 0 else order[::-1]:
                v = variants[name]
                v.start(frames[0].points_C, frames[0].state)
                for f in frames[1:]:
                    t0 = time.perf_counter()
                    est = v.update(f.points_C, f.state)
                    times[name].append(1000.0 * (time.perf_counter() - t0))
                    if name in ("tracker", "no-checks", "mast-multi", "two-sensor", "guard", "guard-no-load") and not est.valid:
                        invalid[name] += 1
                        continue
                    errs[name].append((abs(math.degrees(est.relative_tilt - f.truth.relative_tilt)),
                                       abs(1000.0 * (est.height_offset - f.truth.height_offset))))
        for name in variants:
            e = np.array(errs[name]) if errs[name] else np.full((1, 2), np.nan)
            results[f"{name}/{threads}"] = {**stats(times[name]), "max_tilt_err_deg": float(e[:, 0].max()),
                                            "max_height_err_mm": float(e[:, 1].max()), "invalid": invalid[name]}

    print(f"\n{'variant':>10} {'threads':>7} {'median ms':>9} {'p95 ms':>7} {'Hz':>6} {'max |tilt err|':>14} {'max |height err|':>16}")
    for key, r in results.items():
        name, threads = key.split("/")
        print(f"{name:>10} {threads:>7} {r['median_ms']:9.2f} {r['p95_ms']:7.2f} {r['hz']:6.0f} {r['max_tilt_err_deg']:13.4f}° {r['max_height_err_mm']:14.3f}mm")
    ours = results["tracker/2"]
    ratio = lambda name, th=2: (results[f"{name}/{th}"]["median_ms"] / results[f"tracker/{th}"]["median_ms"]) if f"{name}/{th}" in results else None
    print(f"\nratios of medians (variant / tracker): naive {ratio('naive', 1):.2f} (1 thread), {ratio('naive'):.2f} (2 threads)"
          + (f"; open3d {ratio('open3d', 1):.2f} (1 thread), {ratio('open3d'):.2f} (2 threads)" if o3d is not None else "; open3d n/a"))
    print(f"integrity checks: tracker / no-checks median {results['tracker/1']['median_ms'] / results['no-checks/1']['median_ms']:.3f} (1 thread), "
          f"{ours['median_ms'] / results['no-checks/2']['median_ms']:.3f} (2 threads); "
          f"{ours['median_ms'] - results['no-checks/2']['median_ms']:+.2f} ms per update with 2 threads")
    second = lambda th: results[f"two-sensor/{th}"]["median_ms"] / results[f"mast-multi/{th}"]["median_ms"]
    print(f"second sensor: two-sensor / mast-multi median {second(1):.3f} (1 thread), {second(2):.3f} (2 threads); "
          f"{results['two-sensor/2']['median_ms'] - results['mast-multi/2']['median_ms']:+.2f} ms per update with 2 threads; "
          f"mast-multi / tracker {ratio('mast-multi', 1):.3f} (1 thread), {ratio('mast-multi'):.3f} (2 threads)")
    load = lambda th: results[f"guard/{th}"]["median_ms"] / results[f"guard-no-load/{th}"]["median_ms"]
    print(f"load check: guard / guard-no-load median {load(1):.3f} (1 thread), {load(2):.3f} (2 threads); "
          f"{results['guard/2']['median_ms'] - results['guard-no-load/2']['median_ms']:+.2f} ms per update with 2 threads")
    print(f"goal: update() median <= 10 ms with 2 threads: {'met' if ours['median_ms'] <= 10.0 else 'NOT met'} ({ours['median_ms']:.2f} ms)")
    summary = {
        "update_median_ms": round(ours["median_ms"], 3),
        "update_p95_ms": round(ours["p95_ms"], 3),
        "update_hz": round(ours["hz"], 1),
        "threads": 2,
        "update_median_ms_1thread": round(results["tracker/1"]["median_ms"], 3),
        "update_p95_ms_1thread": round(results["tracker/1"]["p95_ms"], 3),
        "update_hz_1thread": round(results["tracker/1"]["hz"], 1),
        "open3d_median_ms": round(results["open3d/2"]["median_ms"], 3) if o3d is not None else None,
        "open3d_ratio": round(ratio("open3d"), 2) if o3d is not None else None,
        "open3d_ratio_1thread": round(ratio("open3d", 1), 2) if o3d is not None else None,
        "naive_median_ms": round(results["naive/2"]["median_ms"], 3),
        "naive_ratio": round(ratio("naive"), 2),
        "naive_ratio_1thread": round(ratio("naive", 1), 2),
        "no_checks_median_ms": round(results["no-checks/2"]["median_ms"], 3),
        "checks_cost_ms": round(ours["median_ms"] - results["no-checks/2"]["median_ms"], 3),
        "checks_ratio": round(ours["median_ms"] / results["no-checks/2"]["median_ms"], 3),
        "checks_ratio_1thread": round(results["tracker/1"]["median_ms"] / results["no-checks/1"]["median_ms"], 3),
        "mast_multi_median_ms": round(results["mast-multi/2"]["median_ms"], 3),
        "two_sensor_median_ms": round(results["two-sensor/2"]["median_ms"], 3),
        "two_sensor_median_ms_1thread": round(results["two-sensor/1"]["median_ms"], 3),
        "second_sensor_cost_ms": round(results["two-sensor/2"]["median_ms"] - results["mast-multi/2"]["median_ms"], 3),
        "second_sensor_ratio": round(second(2), 3),
        "second_sensor_ratio_1thread": round(second(1), 3),
        "guard_median_ms": round(results["guard/2"]["median_ms"], 3),
        "guard_no_load_median_ms": round(results["guard-no-load/2"]["median_ms"], 3),
        "load_check_cost_ms": round(results["guard/2"]["median_ms"] - results["guard-no-load/2"]["median_ms"], 3),
        "load_check_ratio": round(load(2), 3),
        "load_check_ratio_1thread": round(load(1), 3),
        "two_sensor_max_tilt_err_deg": round(results["two-sensor/2"]["max_tilt_err_deg"], 4),
        "two_sensor_max_height_err_mm": round(results["two-sensor/2"]["max_height_err_mm"], 3),
        "two_sensor_invalid_frames": results["two-sensor/2"]["invalid"],
        "max_tilt_err_deg": round(ours["max_tilt_err_deg"], 4),
        "max_height_err_mm": round(ours["max_height_err_mm"], 3),
        "invalid_frames": ours["invalid"],
        "frames": len(frames) - 1,
        "passes": args.passes,
        "pixels": 640 * 576,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
        "load_average_after": load_average(),
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
