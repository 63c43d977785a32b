"""Where the load check's scatter on a rigid load comes from: noise sources turned off one by one.

The load check (docs/tracker.md, "The load check") compares the joint fit's pitch with the
pallet layer's. On a load that rides its pallet the shift it measures should be zero; what
it reaches instead sets how small a lean the check can catch without false alarms. This
runs one closed-loop scenario (default tall-carton-1.5 with ``configs/mast-guard.yaml``)
side by side under:

- ``none``: no depth noise, no truck-state noise (what is left is geometry and sampling);
- ``camera``: the simulator's depth noise, no truck-state noise;
- ``camera+truck``: both, as configured (the default run).

and prints, per setting, the largest and the median |load shift| of the estimates judged
during lowering (the phases before the withdrawal) and during the withdrawal. The
outcome comes from the simulator's truth; the shift is the tracker's own diagnostic.

Usage: ``MUJOCO_GL=egl .venv/bin/python bench/load_shift.py [--scenario NAME] [--config YAML]``.
About 1.5 min per setting on this machine. The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from palletrack.config import load_config
from palletrack.experiments.runner import run_scenario

ROOT = Path(__file__).resolve().parents[1]
DEG = 180.0 / math.pi
NO_TRUCK_NOISE = ["sim.sensors.fork_height_noise_m=0", "sim.sensors.reach_noise_m=0", "sim.sensors.tilt_noise_deg=0"]
NO_CAMERA_NOISE = ["sim.camera.noise_sigma_m=0", "sim.camera.noise_sigma_fraction=0"]
SETTINGS = {"none": NO_TRUCK_NOISE + NO_CAMERA_NOISE, "camera": NO_TRUCK_NOISE, "camera+truck": []}


def _stats(x: np.ndarray) -> dict:
    x = np.abs(x[np.isfinite(x)]) * DEG
    if x.size == 0:
        return {"judged": 0, "max_deg": None, "median_deg": None}
    return {"judged": int(x.size), "max_deg": round(float(x.max()), 3), "median_deg": round(float(np.median(x)), 3)}


def measure(cfg, scenario: str, overrides: list[str]) -> dict:
    r = run_scenario(cfg, scenario, extra_overrides=overrides)
    est, log = r.estimates, r.log
    withdrawing = np.array(log.cmd_phase) == "withdrawing"
    return {
        "outcome": log.end_reason,
        "lowering": _stats(np.where(~withdrawing, est.load_shift, np.nan)),
        "withdrawal": _stats(np.where(withdrawing, est.load_shift, np.nan)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="tall-carton-1.5")
    ap.add_argument("--config", default=str(ROOT / "src/palletrack/configs/mast-guard.yaml"))
    args = ap.parse_args(argv)
    cfg = load_config(args.config)
    rows = {}
    print(f"{args.scenario}, {Path(args.config).name}: |load shift| of the judged estimates (deg)")
    print(f"{'noise':>14} | {'outcome':>8} | {'lowering max / median (n)':>26} | {'withdrawal max / median (n)':>28}")
    for name, overrides in SETTINGS.items():
        m = rows[name] = measure(cfg, args.scenario, overrides)
        lo, wd = m["lowering"], m["withdrawal"]
        print(f"{name:>14} | {m['outcome']:>8} | {lo['max_deg']!s:>6} / {lo['median_deg']!s:>6} ({lo['judged']:>3})      "
              f"| {wd['max_deg']!s:>6} / {wd['median_deg']!s:>6} ({wd['judged']:>3})")
        sys.stdout.flush()
    print(json.dumps({"bench": "load_shift", "scenario": args.scenario, "config": Path(args.config).name, "settings": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
