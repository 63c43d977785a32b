"""Which registration, and does x/y/yaw degeneracy corrupt tilt and height?

Runs the tracker's ``start`` + one ``update`` over a grid of displaced-pallet cases (three
loads, fork descents up to 300 mm, tilt changes of +-5 deg, relative pitch +-6 deg, height
offsets up to 80 mm, depth noise 2 and 5 mm) with several registration variants, and
prints per variant the worst errors in relative tilt and height offset, the lateral (y)
slide of the estimate, iterations and time. Then the observability of each load's
reference: eigenvalues of its point-to-plane information in the pallet frame, and how much a
y or yaw error would move pitch and z through the information's coupling.

With ``--tall-loads`` it runs issue 14's study instead: tall loads (a 1.0 x 1.0 m box of
1.0-1.8 m) over the lift range, the fixed crop against the adaptive one, and each integrity
check's false alarms on the accuracy suite and detections on tall loads and on loads that
moved on their pallet (docs/tracker.md, "Tall loads", quotes its tables).

With ``--sensors`` it runs issue 14's part 2: tall loads (1.2, 1.5, 1.8 m boxes) over the
lift range seen by the mast camera alone, with a chassis depth camera, and with a chassis
LiDAR (the configurations of ``tests/test_track_multi.py``), through the
``MultiSensorTracker``; docs/tracker.md ("Several sensors") quotes its table.

With ``--leans``: a load that leans on its pallet, the load check (docs/tracker.md, "The
load check"). ``--sensors`` and ``--leans`` live in ``bench/sensor_studies.py``.

Usage: ``.venv/bin/python bench/registration_study.py [--quick] [--tall-loads | --sensors | --leans]``.
The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace

import numpy as np

from palletrack.config import load_config
from palletrack.kinematics import make_camera, make_kinematics, se3
from palletrack.kinematics import ForkState
from palletrack.synthetic import (
    ACCURACY_CORNERS,
    LOADS,
    DepthNoise,
    accuracy_random_cases,
    descent_sequence,
    displaced_case,
    displaced_frame,
    ground_plane,
    load_model,
    make_synthetic_camera,
    pallet_model,
    tall_load_descent,
)
from palletrack.tracking import DOF_NAMES, PalletTracker, tracker_kwargs
from palletrack.tracking.extract import pallet_motion
from palletrack.tracking.integrity import IntegrityParams

CASES = [  # descent m, tilt change deg, relative pitch deg, height offset m
    (0.0, 0, 0, 0.0),
    (0.3, 5, 0, 0.0),
    (0.3, -5, 0, 0.0),
    (0.1, 0, 6, 0.08),
    (0.1, 0, -6, 0.08),
    (0.3, 5, 6, 0.08),
    (0.3, -5, -6, 0.0),
    (0.3, -5, 6, 0.0),
    (0.3, 5, -6, 0.08),
    (0.2, 3, 3, 0.04),
]


def variants(base: dict) -> dict[str, dict]:
    reg = base["registration"]
    crop = base["crop_settings"]
    raw = replace(crop, denoise=None)
    six_gicp = replace(reg, registration_type="GICP", locked_dofs=())
    six_plane = replace(reg, registration_type="PLANE_ICP", locked_dofs=())
    lib_stop = dict(rotation_epsilon=math.radians(0.1), translation_epsilon=1e-3, max_iterations=20)
    return {
        "constrained PLANE_ICP, y+yaw locked, denoised (default)": base,
        "constrained PLANE_ICP, y+yaw locked, raw": {**base, "crop_settings": raw},
        "small_gicp GICP 6-DoF, denoised": {**base, "registration": six_gicp},
        "small_gicp GICP 6-DoF, raw": {**base, "registration": six_gicp, "crop_settings": raw},
        "small_gicp PLANE_ICP 6-DoF, raw": {**base, "registration": six_plane, "crop_settings": raw},
        "small_gicp PLANE_ICP 6-DoF, library stop criteria, raw": {
            **base, "registration": replace(six_plane, **lib_stop), "crop_settings": raw,
        },
    }


def pose_error(tracker: PalletTracker, frame, est) -> np.ndarray:
    """(dx, dy, dz) m and (droll, dpitch, dyaw) rad of the estimate in the true pallet frame."""
    kin = tracker.kinematics
    T_C_P_true = se3.invert(kin.T_o_rgbd(frame.state)) @ frame.T_o_pallet
    T_C_P_est = est.T_C_correction @ kin.T_C_fork(frame.state) @ kin.T_fork_pallet
    E = se3.invert(T_C_P_true) @ T_C_P_est
    return np.array([*E[:3, 3], se3.roll(E), se3.pitch(E), se3.yaw(E)])


def coupling(info: np.ndarray) -> dict[str, float]:
    """How far pitch (deg) and z (mm) move per mm of y slide / per degree of yaw error when
    the other DoFs re-optimise: -(H_OO^-1 H_OU) of the information matrix."""
    names = list(DOF_NAMES)
    U = [names.index("y"), names.index("yaw")]
    O = [i for i in range(6) if i not in U]
    S = -np.linalg.solve(info[np.ix_(O, O)], info[np.ix_(O, U)])
    o = {n: k for k, n in enumerate(names[i] for i in O)}
    return {
        "pitch_deg_per_mm_y": math.degrees(S[o["pitch"], 0]) * 1e-3,
        "z_mm_per_mm_y": S[o["z"], 0],
        "pitch_deg_per_deg_yaw": S[o["pitch"], 1],
        "z_mm_per_deg_yaw": 1e3 * S[o["z"], 1] * math.pi / 180,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer cases (for a smoke run)")
    ap.add_argument("--tall-loads", action="store_true", help="issue 14: tall loads, adaptive crop, integrity checks")
    ap.add_argument("--sensors", action="store_true", help="issue 14 part 2: tall loads seen by several sensors")
    ap.add_argument("--leans", action="store_true", help="issue 14: a load leaning on its pallet, the load check")
    args = ap.parse_args(argv)
    if args.leans or args.sensors:  # several sensors: their own file, the same flags
        from sensor_studies import lean_study, sensor_study

        return lean_study(args.quick) if args.leans else sensor_study(args.quick)
    if args.tall_loads:
        return tall_load_study(args.quick)
    cfg = load_config()
    kin = make_kinematics(cfg)
    p = cfg.pallet
    base = tracker_kwargs(cfg)
    cases = CASES[::3] if args.quick else CASES
    sigmas = (0.002, 0.005)
    # render once, run every variant on the same frames
    scenes = []
    for load in LOADS:
        model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load=load)
        for sigma in sigmas:
            cam = make_synthetic_camera(cfg, DepthNoise(sigma_m=sigma), seed=11)
            for dh, dtilt, rp, dz in cases:
                f0, f1 = displaced_case(
                    kin, cam, model, p.height_m, descent=dh, tilt_change=math.radians(dtilt),
                    relative_pitch=math.radians(rp), height_offset=dz,
                )
                scenes.append((load, sigma, (dh, dtilt, rp, dz), f0, f1))
    print(f"{len(scenes)} cases: loads {LOADS}, sigma {[1000 * s for s in sigmas]} mm, cases (descent m, tilt deg, rel. pitch deg, offset m) {cases}")
    summary = {}
    for name, kwargs in variants(base).items():
        rows = []
        for load, sigma, case, f0, f1 in scenes:
            tr = PalletTracker(kin, make_camera(cfg), **kwargs)
            tr.start(f0.points_C, f0.state)
            t = time.perf_counter()
            est = tr.update(f1.points_C, f1.state)
            dt = time.perf_counter() - t
            if est.valid:
                err = pose_error(tr, f1, est)
                rows.append(dict(load=load, sigma=sigma, valid=True, tilt=math.degrees(est.relative_tilt - f1.truth.relative_tilt),
                                 height=1e3 * (est.height_offset - f1.truth.height_offset), x=1e3 * err[0], y=1e3 * err[1],
                                 yaw=math.degrees(err[5]), it=est.iterations, ms=1e3 * dt))
            else:
                rows.append(dict(load=load, sigma=sigma, valid=False, reason=est.reason, it=est.iterations, ms=1e3 * dt))
        print(f"\n== {name}")
        print(f"{'load':>9} {'sigma':>5} {'invalid':>7} {'|tilt| max':>10} {'|height| max':>12} {'|x| max':>8} {'|y| max':>8} {'|yaw| max':>9} {'iter med':>8} {'ms med':>7}")
        per = {}
        for load in LOADS:
            for sigma in sigmas:
                rs = [r for r in rows if r["load"] == load and r["sigma"] == sigma]
                ok = [r for r in rs if r["valid"]]
                bad = len(rs) - len(ok)
                mx = lambda k: max((abs(r[k]) for r in ok), default=float("nan"))
                per[f"{load}/{1000 * sigma:.0f}mm"] = dict(invalid=bad, tilt_deg=mx("tilt"), height_mm=mx("height"), y_mm=mx("y"))
                print(f"{load:>9} {1000 * sigma:4.0f}mm {bad:7d} {mx('tilt'):9.4f}° {mx('height'):10.3f}mm {mx('x'):6.2f}mm {mx('y'):6.2f}mm "
                      f"{mx('yaw'):8.3f}° {np.median([r['it'] for r in rs]):8.0f} {np.median([r['ms'] for r in rs]):7.1f}")
        summary[name] = per

    print("\n== observability of the start reference (pallet frame, point-to-plane information, sigma = 2 mm)")
    obs = {}
    for load in LOADS:
        model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load=load)
        cam = make_synthetic_camera(cfg, DepthNoise(sigma_m=0.002), seed=11)
        f0, _ = displaced_case(kin, cam, model, p.height_m)
        tr = PalletTracker(kin, make_camera(cfg), **base)
        tr.start(f0.points_C, f0.state)
        H = tr.reference.information
        w, V = np.linalg.eigh(H)
        std = np.sqrt(np.diag(np.linalg.inv(H))) * 0.002
        dom = [DOF_NAMES[int(np.argmax(np.abs(V[:, i])))] for i in range(6)]
        c = coupling(H)
        print(f"{load:>9}: eigenvalues {np.array2string(w, precision=0, floatmode='fixed')} (dominant DoF {dom}); "
              f"ratio min/max {w[0] / w[-1]:.4f}")
        print(f"{'':>9}  std at 2 mm: roll {math.degrees(std[0]):.4f}° pitch {math.degrees(std[1]):.4f}° yaw {math.degrees(std[2]):.4f}° "
              f"x {1e3 * std[3]:.2f} y {1e3 * std[4]:.2f} z {1e3 * std[5]:.3f} mm")
        print(f"{'':>9}  coupling: pitch {c['pitch_deg_per_mm_y']:+.5f}°/mm of y, z {c['z_mm_per_mm_y']:+.4f} mm/mm of y, "
              f"pitch {c['pitch_deg_per_deg_yaw']:+.4f}°/° of yaw, z {c['z_mm_per_deg_yaw']:+.3f} mm/° of yaw")
        obs[load] = dict(eigenvalues=[float(x) for x in w], dominant=dom, **c)
    print(json.dumps({"variants": summary, "observability": obs}))
    return 0


# ============================================================================ issue 14
def would_be_error(tracker: PalletTracker, frame, est) -> float:
    """Relative-tilt error (deg) of the registration behind ``est``, valid or not (NaN when
    no registration converged to a pose)."""
    reg = tracker.last_registration
    if reg is None or reg.reason is not None or est.reason and not est.reason.startswith("integrity"):
        return float("nan")
    kin = tracker.kinematics
    m = pallet_motion(reg.T_C_P, kin.T_o_rgbd(frame.state), kin.T_C_fork(frame.state), kin.T_fork_pallet, 0.0)
    return math.degrees(m.relative_tilt - frame.truth.relative_tilt)


def run_frames(tracker: PalletTracker, start: tuple, frames) -> list[dict]:
    """Start on ``start`` (points_C, state), update on ``frames``; one row per update."""
    tracker.start(*start)
    rows = []
    for f in frames:
        est = tracker.update(f.points_C, f.state)
        checks = {c.name: (c.failed, c.applicable) for c in est.integrity.checks}
        rows.append(dict(valid=est.valid, err=would_be_error(tracker, f, est), fitness=est.fitness, rmse=est.inlier_rmse,
                         score=est.integrity.score, checks=checks, reason=est.reason))
    return rows


def count_checks(rows: list[dict], names=("residuals", "parts")) -> dict:
    """Per check: frames it failed, frames it could not judge; plus frames by error."""
    out = {"frames": len(rows), "invalid": int(sum(not r["valid"] for r in rows))}
    for n in names:
        out[f"{n}_failed"] = int(sum(r["checks"].get(n, (False, True))[0] for r in rows))
        out[f"{n}_unjudged"] = int(sum(not r["checks"].get(n, (False, True))[1] for r in rows))
    return out


def moved_load_rows(cfg, kin, make, quick: bool) -> list[dict]:
    """Rows of :func:`run_frames` for a load that moved on its pallet: leaning back by 0.25,
    0.5 or 1 deg or forward by 0.5 deg about its near bottom edge, or sliding 20 mm forward,
    over the accuracy corners; ``row["motion"]`` says which."""
    p = cfg.pallet
    moved = []  # a load that leans back on its pallet by an angle, or slides 20 mm
    pallet = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="none")
    for load in ("carton", "irregular"):
        lm = load_model(p.length_m, p.width_m, load)
        x_near = lm.bounds()[0][0]
        state0 = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)
        T0 = kin.T_o_pallet(state0)
        f0 = make_synthetic_camera(cfg, DepthNoise(sigma_m=0.002), seed=100).render(kin.T_o_rgbd(state0), pallet, T0, [ground_plane()], others=[(lm, T0)])
        start = (f0, state0)
        for c in ACCURACY_CORNERS[:: 4 if quick else 2]:
            for motion in ("lean 0.25", "lean 0.5", "lean 1.0", "lean -0.5", "slide 20 mm"):
                if motion.startswith("lean"):
                    edge = se3.translation(x_near, 0.0, 0.0)
                    T_P_load = edge @ se3.rot_y(-math.radians(float(motion.split()[1]))) @ se3.invert(edge)
                else:
                    T_P_load = se3.translation(0.02, 0.0, 0.0)
                f = displaced_frame(kin, make_synthetic_camera(cfg, DepthNoise(sigma_m=0.002), seed=3), pallet, p.height_m, state0, *c,
                                    others=[(lm, T_P_load)])
                rows = run_frames(make(), start, [f])
                for r in rows:
                    r["motion"] = motion
                moved += rows

    return moved


def by_motion(rows: list[dict]) -> dict:
    """Per load motion: frames, worst |error| of the fit, frames the parts check failed."""
    out = {}
    for motion in dict.fromkeys(r["motion"] for r in rows):
        sel = [r for r in rows if r["motion"] == motion]
        errs = [abs(r["err"]) for r in sel if math.isfinite(r["err"])]
        c = count_checks(sel)
        out[motion] = dict(frames=len(sel), err_min=min(errs), err_max=max(errs), parts_failed=c["parts_failed"], invalid=c["invalid"])
        print(f"     {motion:>12}: {len(sel):3d} frames, |err| {min(errs):.2f}-{max(errs):.2f}°, parts failed {c['parts_failed']:3d}, invalid {c['invalid']:3d}")
    return out


def tall_load_study(quick: bool) -> int:
    cfg = load_config()
    kin = make_kinematics(cfg)
    p = cfg.pallet
    cam_intr = make_camera(cfg)
    base = {**tracker_kwargs(cfg), "tall_load": None}  # the crop and the checks on tall loads: the tall-load rule off
    fixed = {**base, "crop_settings": replace(base["crop_settings"], adaptive=False), "integrity": IntegrityParams(enabled=False)}
    adaptive = {**base, "integrity": IntegrityParams(enabled=False)}
    variants = {"fixed crop (before)": fixed, "adaptive crop": adaptive, "adaptive crop + integrity": base}
    make = lambda kw: PalletTracker(kin, cam_intr, **kw)
    noise = DepthNoise.like_simulator(cfg)
    heights = (1.0, 1.4) if quick else (1.0, 1.2, 1.4, 1.6, 1.8)
    starts = (0.5, 1.2) if quick else (0.3, 0.5, 0.8, 1.2, 1.5, 1.8)
    counts = (2, 5) if quick else (2, 5, 10, 20)

    print("== tall loads: a 1.0 x 1.0 m box on the pallet; the fork lowers 0.2 m and tilts to -3 deg while the pallet")
    print("   pivots on its far edge to -2.8 deg, in N frames (N = 2: one jump); depth noise as in the simulator")
    print(f"   load heights {heights} m, fork heights at start {starts} m, N {counts}, modes pivot/land")
    table = {}
    all_rows = {v: [] for v in variants}
    for H in heights:
        model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="box", load_size=(1.0, 1.0, H))
        for h0 in starts:
            cell = {v: [] for v in variants}
            extent = None
            for n in counts:
                for mode in ("pivot", "land"):
                    frames = list(tall_load_descent(kin, make_synthetic_camera(cfg, noise, seed=n), model, p.height_m, h0, n, mode))
                    for v, kw in variants.items():
                        tr = make(kw)
                        rows = run_frames(tr, (frames[0].points_C, frames[0].state), frames[1:])
                        cell[v] += rows
                        if v == "adaptive crop":
                            extent = tr.load_extent
            table[(H, h0)] = (cell, extent)
            for v in variants:
                all_rows[v] += cell[v]
    print(f"\n{'load m':>6} {'fork m':>6} {'seen top':>9} | " + " | ".join(f"{v:^34}" for v in variants))
    print(f"{'':>6} {'':>6} {'':>9} | " + " | ".join(f"{'worst valid err, fit/RMSE, invalid':^34}" for _ in variants))
    summary_rows = []
    for (H, h0), (cell, extent) in table.items():
        parts = []
        for v in variants:
            valid = [r for r in cell[v] if r["valid"] and math.isfinite(r["err"])]
            w = max(valid, key=lambda r: abs(r["err"])) if valid else None
            inv = sum(not r["valid"] for r in cell[v])
            parts.append(f"{abs(w['err']):6.3f}° {w['fitness']:.2f}/{1000 * w['rmse']:4.1f}mm {inv:3d}/{len(cell[v]):<3d}" if w else f"{'none valid':>22} {inv:3d}/{len(cell[v])}")
            summary_rows.append(dict(load=H, fork=h0, variant=v, worst_valid_deg=abs(w["err"]) if w else None, invalid=inv, frames=len(cell[v])))
        top = f"{extent.top:.2f}{'' if extent.top_seen else '*'}" if extent else "-"
        print(f"{H:6.1f} {h0:6.1f} {top:>9} | " + " | ".join(f"{x:^34}" for x in parts))
    print("   seen top: the load's extent measured at start (m above the deck); * = cut by the camera's 0.5 m minimum range")
    for v in variants:
        bad = [r for r in all_rows[v] if r["valid"] and abs(r["err"]) > 0.25]
        print(f"   {v}: {len(bad)} valid estimates off by more than 0.25 deg, worst "
              f"{max((abs(r['err']) for r in all_rows[v] if r['valid']), default=float('nan')):.3f} deg")

    # ---------------------------------------------------------------- each check
    print("\n== integrity checks: false alarms and detections (frames)")
    suite = []
    for sigma in (0.002, 0.005):
        model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="carton")
        state0 = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)
        f0 = make_synthetic_camera(cfg, DepthNoise(sigma_m=sigma), seed=100).render(kin.T_o_rgbd(state0), model, kin.T_o_pallet(state0), [ground_plane()])
        start = (f0, state0)
        for c in ACCURACY_CORNERS[:: 4 if quick else 1]:
            f = displaced_frame(kin, make_synthetic_camera(cfg, DepthNoise(sigma_m=sigma), seed=1), model, p.height_m, state0, *c)
            suite += run_frames(make(base), start, [f])
    for c in accuracy_random_cases(4 if quick else 10, seed=7):
        c = dict(c)
        load, sigma, seed = c.pop("load"), c.pop("sigma"), c.pop("seed")
        model = pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load=load)
        state0 = ForkState(reach=0.1, fork_height=1.2, tilt=0.0, limit_switch=True)
        f0 = make_synthetic_camera(cfg, DepthNoise(sigma_m=sigma), seed=100).render(kin.T_o_rgbd(state0), model, kin.T_o_pallet(state0), [ground_plane()])
        start = (f0, state0)
        f = displaced_frame(kin, make_synthetic_camera(cfg, DepthNoise(sigma_m=sigma), seed=seed), model, p.height_m, state0,
                            c.pop("descent"), c.pop("tilt_deg"), c.pop("pitch_deg"), c.pop("offset"), **c)
        suite += run_frames(make(base), start, [f])
    frames = list(descent_sequence(kin, make_synthetic_camera(cfg, DepthNoise(sigma_m=0.002), seed=5),
                                   pallet_model(p.length_m, p.width_m, p.height_m, p.deck_thickness_m, load="carton"), p.height_m,
                                   descent=0.22, speed=0.1, rate_hz=5.0, surface_pitch=math.radians(-3.0)))
    suite += run_frames(make(base), (frames[0].points_C, frames[0].state), frames[1:])

    moved = moved_load_rows(cfg, kin, lambda: make(base), quick)

    def report(name, rows, bins=((0.0, 0.05), (0.05, 0.25), (0.25, 1e9))):
        print(f"   {name}: {len(rows)} frames")
        out = {}
        for lo, hi in bins:
            sel = [r for r in rows if math.isfinite(r["err"]) and lo <= abs(r["err"]) < hi]
            if not sel:
                continue
            c = count_checks(sel)
            out[f"{lo}-{hi}"] = c
            label = f"|err| {lo:.2f}-{hi:.2f}°" if hi < 1e8 else f"|err| > {lo:.2f}°"
            print(f"     {label:>17}: {c['frames']:4d} frames, residuals failed {c['residuals_failed']:4d}, "
                  f"parts failed {c['parts_failed']:4d} (could not judge {c['parts_unjudged']:4d}), invalid {c['invalid']:4d}")
        other = [r for r in rows if not math.isfinite(r["err"])]
        if other:
            print(f"     no converged pose: {len(other)} frames (invalid before the checks)")
        return out

    result = {
        "suite": report("accuracy suite (false alarms = failures at |err| < 0.05 deg)", suite),
        "tall": report("tall loads, adaptive crop", all_rows["adaptive crop + integrity"]),
        "moved_load": report("loads that moved on the pallet (lean back 0.25/0.5/1.0 deg, forward 0.5 deg, slide 20 mm)", moved),
        "moved_by_motion": by_motion(moved),
    }
    print(json.dumps({"tall_table": summary_rows, "checks": result}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
