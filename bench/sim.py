"""Real-time factor of the MuJoCo simulator: (a) physics alone, (b) physics + camera at 10 Hz
and 30 Hz (640x576). Prints one line per measurement and ends with one JSON line.

Each figure is the median of ``--repeats`` runs of ``--seconds`` simulated seconds of a
scripted unloading descent (0.05 m/s) in scenario ``--scenario`` (default paper-sim-1:
carton box onto the suspended truck bed), truck state at 50 Hz, controller at 50 Hz.
RTF = simulated time / wall time; > 1 is faster than real time.

    .venv/bin/python bench/sim.py [--scenario NAME] [--seconds 10] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from palletrack.config import load_config
from palletrack.control import ForkCommand, Phase
from palletrack.sim import UnloadEnv


def rtf(scenario: str, seconds: float, *, camera: bool, rate_hz: float = 10.0, backend: str | None = None) -> tuple[float, str]:
    env = UnloadEnv(load_config(), scenario, overrides=[f"camera.rate_hz={rate_hz:g}"], camera=camera,
                    camera_backend=backend)
    env.reset()
    cmd = ForkCommand(lift_velocity=-0.05, tilt_reference=0.0, drive_velocity=0.0, phase=Phase.LOWERING)
    n = int(round(seconds / env.control_period))
    t0 = time.perf_counter()
    for _ in range(n):
        env.step(cmd)
    wall = time.perf_counter() - t0
    used = env.camera.backend if camera else "-"
    env.close()
    return n * env.control_period / wall, used


def median_rtf(label: str, repeats: int, **kw) -> float:
    runs = [rtf(**kw) for _ in range(repeats)]
    values = [r for r, _ in runs]
    med = statistics.median(values)
    print(f"{label:34s} RTF median {med:7.2f}x  (runs: {', '.join(f'{v:.2f}' for v in values)}; camera: {runs[0][1]})",
          flush=True)
    return med


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-sim-1")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--extra", action="store_true", help="also ray casting and the cabbage-cage scenario")
    a = ap.parse_args()
    common = dict(scenario=a.scenario, seconds=a.seconds)
    print(f"palletrack simulator benchmark: scenario {a.scenario}, {a.seconds:g} s simulated, median of {a.repeats}")
    out = {
        "rtf_physics": median_rtf("physics alone", a.repeats, camera=False, **common),
        "rtf_camera_10hz": median_rtf("physics + camera 10 Hz", a.repeats, camera=True, rate_hz=10, **common),
        "rtf_camera_30hz": median_rtf("physics + camera 30 Hz", a.repeats, camera=True, rate_hz=30, **common),
    }
    if a.extra:
        median_rtf("physics + camera 10 Hz, ray casting", a.repeats, camera=True, rate_hz=10, backend="raycast", **common)
        median_rtf("physics + camera 30 Hz, ray casting", a.repeats, camera=True, rate_hz=30, backend="raycast", **common)
        median_rtf("physics alone, paper-sim-3 (cabbages)", a.repeats, camera=False, scenario="paper-sim-3",
                   seconds=a.seconds)
        median_rtf("paper-sim-3 + camera 10 Hz", a.repeats, camera=True, rate_hz=10, scenario="paper-sim-3",
                   seconds=a.seconds)
    print(json.dumps({k: round(v, 3) for k, v in out.items()}))


if __name__ == "__main__":
    main()
