"""Which registration, and does x/y/yaw degeneracy corrupt tilt and height?

Runs the tracker's ``start`` + one ``update`` over a grid of displaced-pallet cases (three
loads, fork descents up to 300 mm, tilt changes of +-5 deg, relative pitch +-6 deg, height
offsets up to 80 mm, depth noise 2 and 5 mm) with several registration variants, and
prints per variant the worst errors in relative tilt and height offset, the lateral (y)
slide of the estimate, iterations and time. Then the observability of each load's
reference: eigenvalues of its point-to-plane information in the pallet frame, and how much a
y or yaw error would move pitch and z through the information's coupling.

Usage: ``.venv/bin/python bench/registration_study.py [--quick]``. The last line is JSON.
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
from palletrack.synthetic import LOADS, DepthNoise, displaced_case, make_synthetic_camera, pallet_model
from palletrack.tracking import DOF_NAMES, PalletTracker, tracker_kwargs
from palletrack.tracking.steps import DenoiseParams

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
    args = ap.parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
