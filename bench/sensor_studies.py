"""Issue 14's studies on several sensors, run by ``bench/registration_study.py --sensors``
and ``--leans`` (docs/tracker.md, "Several sensors" and "The load check", quote their tables).

- :func:`sensor_study`: tall loads (1.2, 1.5, 1.8 m boxes) over the lift range seen by the
  mast camera alone, with a chassis depth camera, with a chassis LiDAR, and those alone;
- :func:`lean_study`: a load that leans back on its pallet during the descent, seen by the
  mast camera alone, with the low chassis camera, with the guard camera.

The mounts are the presets' (``src/palletrack/configs``), read by the tests. The last line
printed is JSON.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from palletrack.config import load_config
from palletrack.kinematics import make_kinematics
from palletrack.synthetic import DepthNoise, make_synthetic_camera, pallet_model, tall_load_descent
from palletrack.tracking import tracker_kwargs

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def sensor_study(quick: bool) -> int:
    """Worst valid errors and invalid frames per load height, fork height at start and
    sensor set, on issue 14's descent (8 frames, simulator-like noise)."""

    from test_track_multi import CHASSIS, LIDAR, MAST  # the tested mounts, one home

    from palletrack.kinematics import make_sensors
    from palletrack.synthetic import LidarNoise, make_synthetic_sensor, sensor_clouds
    from palletrack.tracking import MultiSensorTracker, SensorFrame

    cfg = load_config(overrides={"sensors": [MAST, CHASSIS, LIDAR]})
    kin, sensors = make_kinematics(cfg), make_sensors(cfg)
    p = cfg.pallet
    noise = DepthNoise.like_simulator(cfg)
    sets = {"mast": ["mast"], "mast+chassis cam": ["mast", "chassis"], "mast+chassis lidar": ["mast", "lidar"],
            "chassis cam": ["chassis"], "chassis lidar": ["lidar"]}
    heights = (1.8,) if quick else (1.2, 1.5, 1.8)
    starts = (0.3, 1.4) if quick else (0.3, 0.8, 1.4)
    print("== several sensors: a 1.0 x 1.0 m box on the pallet; the fork lowers 0.2 m and tilts to -3 deg while the pallet")
    print("   pivots on its far edge to -2.8 deg, 8 frames, simulator-like noise; per sensor set: worst |tilt err| / |height err|")
    print("   of a valid estimate, invalid frames (of 7)")
    print(f"{'load m':>6} {'fork m':>6} | " + " | ".join(f"{k:>26}" for k in sets))
    rows, worst_any, any_valid = [], {k: 0.0 for k in sets}, {k: False for k in sets}
    for H in heights:
        model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="box", load_size=(1.0, 1.0, H))
        for h0 in starts:
            frames = list(tall_load_descent(kin, make_synthetic_camera(cfg, noise, seed=1), model, p.height_m, h0, 8, "pivot"))
            casters = {s.name: make_synthetic_sensor(s, noise if s.camera is not None else LidarNoise(0.01), seed=k + 3)
                       for k, s in enumerate(sensors)}
            clouds = sensor_clouds(kin, sensors, casters, model, frames)
            cells, row = [], {"load_m": H, "fork_m": h0}
            for label, names in sets.items():
                order = [s for n in names for s in sensors if s.name == n]
                # the fit of pallet and load on a rigid load: the tall-load rule off
                tracker = MultiSensorTracker(kin, order, **{**tracker_kwargs(cfg), "tall_load": None})
                try:
                    tracker.start_frames([SensorFrame(n, clouds[0][n], frames[0].state) for n in names])
                except ValueError as exc:
                    cells.append(f"{'start: too few points':>26}")
                    row[label] = {"start_failed": str(exc)}
                    continue
                errs, invalid = [], 0
                for k in range(1, len(frames)):
                    e = tracker.update_frames([SensorFrame(n, clouds[k][n], frames[k].state) for n in names])
                    if e.valid:
                        t = frames[k].truth
                        errs.append((abs(math.degrees(e.relative_tilt - t.relative_tilt)), abs(1000 * (e.height_offset - t.height_offset))))
                    else:
                        invalid += 1
                w = np.max(errs, axis=0) if errs else (float("nan"), float("nan"))
                worst_any[label] = max(worst_any[label], float(w[0]) if errs else 0.0)
                any_valid[label] |= bool(errs)
                cells.append(f"{w[0]:8.3f}° {w[1]:7.2f}mm {invalid:3d}/7")
                row[label] = {"worst_tilt_deg": float(w[0]), "worst_height_mm": float(w[1]), "invalid": invalid}
            print(f"{H:6.1f} {h0:6.1f} | " + " | ".join(f"{c:>26}" for c in cells), flush=True)
            rows.append(row)
    for label, w in worst_any.items():
        if not any_valid[label]:
            print(f"   {label}: no valid estimate")
            continue
        print(f"   {label}: worst valid |tilt err| {w:.3f} deg ({'OK' if w <= 0.25 else 'ABOVE'} 0.25 deg)")
    print(json.dumps({"sensor_table": rows, "worst_valid_tilt_deg": worst_any}))
    return 0


def lean_study(quick: bool) -> int:
    """A load that leans back on its pallet during issue 14's descent (0 at start, the full
    lean at the last of 8 frames), per load, lean, fork height at start and sensor set:
    worst |relative-tilt error| of a valid estimate, invalid frames, the frame the load check
    first failed, and the largest |load shift| it measured."""

    from test_track_load_check import GUARD
    from test_track_multi import CHASSIS, MAST  # the tested mounts, one home

    from palletrack.kinematics import make_sensors
    from palletrack.synthetic import leaning_load, make_synthetic_sensor, sensor_clouds
    from palletrack.synthetic.scene import load_model
    from palletrack.tracking import MultiSensorTracker, SensorFrame

    cfg = load_config(overrides={"sensors": [MAST, CHASSIS, GUARD]})
    kin, sensors = make_kinematics(cfg), make_sensors(cfg)
    p = cfg.pallet
    noise = DepthNoise.like_simulator(cfg)
    pallet = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="none")
    loads = {"carton 0.75 m": ("carton", (1.0, 1.0, 1.0)), "box 1.2 m": ("box", (1.0, 1.0, 1.2)), "box 1.5 m": ("box", (1.0, 1.0, 1.5))}
    leans = (0.0, 1.0) if quick else (0.0, 0.5, 1.0)
    starts = (0.3,) if quick else (0.3, 0.8, 1.4)
    sets = {"mast": ["mast"], "mast+chassis cam": ["mast", "chassis"], "mast+guard cam": ["mast", "guard"]}
    print("== a load leaning back on its pallet (about its near bottom edge) while the pallet does issue 14's descent (8 frames)")
    print("   mounts: chassis cam low on the chassis at the pallet's front (configs/two-sensors.yaml), guard cam high on the")
    print("   chassis at its side (configs/mast-guard.yaml); per sensor set: worst |tilt err| of a valid estimate / invalid")
    print("   frames of 7 / first frame the load check failed / max |load shift| (frames it judged)")
    print(f"{'load':>13} {'lean°':>5} {'fork m':>6} | " + " | ".join(f"{k:>36}" for k in sets))
    rows, worst = [], {k: {} for k in sets}
    for label, (kind, size) in loads.items():
        lm = load_model(p.length_m, p.width_m, kind, size)
        for lean in leans:
            for h0 in starts:
                frames = list(tall_load_descent(kin, make_synthetic_camera(cfg, noise, seed=1), pallet, p.height_m, h0, 8, "pivot"))
                casters = {s.name: make_synthetic_sensor(s, noise, seed=k + 3) for k, s in enumerate(sensors)}
                clouds = sensor_clouds(kin, sensors, casters, pallet, frames, leaning_load(lm, math.radians(lean), len(frames)))
                row, cells = {"load": label, "lean_deg": lean, "fork_m": h0}, []
                for name, names in sets.items():
                    # what each set makes of a lean, the check optional (the tall-load rule off)
                    tr = MultiSensorTracker(kin, [s for n in names for s in sensors if s.name == n],
                                            **{**tracker_kwargs(cfg), "tall_load": None})
                    tr.start_frames([SensorFrame(n, clouds[0][n], frames[0].state) for n in names])
                    errs, invalid, caught, shifts = [], 0, None, []
                    for k in range(1, len(frames)):
                        e = tr.update_frames([SensorFrame(n, clouds[k][n], frames[k].state) for n in names])
                        if math.isfinite(e.load_shift):
                            shifts.append(abs(math.degrees(e.load_shift)))
                        if e.valid:
                            errs.append(abs(math.degrees(e.relative_tilt - frames[k].truth.relative_tilt)))
                        else:
                            invalid += 1
                            if caught is None and "load: " in (e.reason or ""):
                                caught = k
                    w = max(errs) if errs else float("nan")
                    s_max = max(shifts) if shifts else float("nan")
                    worst[name][lean] = max(worst[name].get(lean, 0.0), w if errs else 0.0)
                    cells.append(f"{w:7.2f}° {invalid:2d}/7 {'-' if caught is None else caught:>3} {s_max:6.2f}°"
                                 + (" (judged 0)" if not shifts else f" (judged {len(shifts)})"))
                    row[name] = dict(worst_valid_tilt_deg=w, invalid=invalid, caught_at=caught, max_load_shift_deg=s_max, judged=len(shifts))
                print(f"{label:>13} {lean:5.1f} {h0:6.1f} | " + " | ".join(f"{c:>36}" for c in cells), flush=True)
                rows.append(row)
    for name, per in worst.items():
        print(f"   {name}: worst valid |tilt err| by lean " + ", ".join(f"{lean:.1f} deg: {w:.2f} deg" for lean, w in per.items()))
    print(json.dumps({"lean_table": rows, "worst_valid_tilt_deg": {k: {str(a): b for a, b in v.items()} for k, v in worst.items()}}))
    return 0
