"""Unload time, paper mode at the paper's 5 Hz vs fast mode at camera rate (issue 12).

Runs every scenario of the set twice side by side in the simulator -- ``controller.mode:
paper`` with ``camera.rate_hz=5`` and ``controller.mode: fast`` with ``camera.rate_hz=30`` --
plus fast mode at 15 and 10 Hz (``--rates``) to show how the gain depends on the tracking
rate. The set is the paper's eight scenarios plus ``--sweep-sample N`` runs of the default
sweep (``configs/sweep.yaml``: its first N runs that the proposed controller gets without a
fault and on a feasible surface, with their drawn settings and seeds; the mode and camera rate
are the benchmark's). Outcomes come from the simulator's truth (drag, tips out). Per run: unload time and
its phases (lowering, aligning, withdrawal), drag, final true relative tilt. Prints a table
and ends with one JSON line: ``median_speedup`` (paper time / fast time at 30 Hz),
``min_speedup``, ``drags_fast``, ``drags_paper``, ``unsafe_fast``, the speedup per rate.

    .venv/bin/python bench/unload.py [--scenarios ...] [--sweep-sample 6] [--seeds 0 1] [--rates 30 15 10]
                                     [--workers 2]
                                     [--rows out/unload.jsonl] [--plot docs/unload_vs_rate.png]

``--rows`` keeps every run as a JSON line; ``--plot`` draws the unload time per scenario
against the tracking rate (paper mode at 5 Hz for reference), from the runs or, with
``--from-rows``, from a kept file.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

PAPER = [f"paper-sim-{i}" for i in range(1, 5)] + [f"paper-truck-{i}" for i in range(1, 5)]
#: keys the benchmark sets itself (a sweep run's drawn values for them are dropped)
OWN_KEYS = ("controller.mode", "camera.rate_hz")


def sweep_sample(n: int) -> list[tuple[str, str, int, tuple[str, ...]]]:
    """``(label, scenario, seed, overrides)`` of the default sweep's first ``n`` runs of the
    proposed controller without a fault on a feasible surface (the sweep's own draw)."""
    from palletrack.config import load_config
    from palletrack.sweep.sampling import draw_run
    from palletrack.sweep.spec import load_spec

    spec, base = load_spec(), load_config()
    out, i = [], 0
    while len(out) < n and i < spec.runs:
        d = draw_run(spec, base, i)
        i += 1
        if d.task.controller != "proposed" or d.fault != "none" or not d.feasibility.feasible:
            continue
        sets = tuple(o for o in d.task.overrides if o.split("=", 1)[0] not in OWN_KEYS)
        out.append((f"sweep-{d.task.index}", d.task.scenario, d.task.seed, sets))
    return out


def one(job):
    label, name, seed, base_sets, mode, rate = job
    from palletrack.config import load_config
    from palletrack.experiments.runner import run_scenario

    sets = [*base_sets, f"controller.mode={mode}", f"camera.rate_hz={rate}", "tracker.num_threads=1"]
    r = run_scenario(load_config(), name, seed=seed, extra_overrides=sets).record
    return {
        "scenario": label, "seed": seed, "mode": mode, "rate_hz": rate, "controller": r.controller,
        "outcome": r.outcome, "halt_reason": r.halt_reason, "unload_s": r.unload_time_s, "drag_mm": r.drag_mm,
        "final_true_rel_deg": r.final_true_relative_tilt_deg, "phases": r.phase_s,
        "wall_s": r.wall_time_s,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="*", default=PAPER)
    ap.add_argument("--sweep-sample", type=int, default=6, help="runs drawn from the default sweep")
    ap.add_argument("--seeds", nargs="*", type=int, default=[0])
    ap.add_argument("--rates", nargs="*", type=float, default=[30.0, 15.0, 10.0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rows", default=None, help="write every run as JSON Lines here")
    ap.add_argument("--plot", default=None, help="PNG of unload time vs tracking rate")
    ap.add_argument("--from-rows", default=None, help="re-use the runs kept in this JSON Lines file")
    a = ap.parse_args(argv)
    if a.from_rows:
        with open(a.from_rows) as f:
            rows = [json.loads(line) for line in f if line.strip()]
        return report(rows, a)
    cases = [(name, name, seed, ()) for name in a.scenarios for seed in a.seeds] + sweep_sample(a.sweep_sample)
    jobs = []
    for case in cases:
        jobs.append((*case, "paper", 5.0))
        jobs += [(*case, "fast", r) for r in a.rates]
    with ProcessPoolExecutor(a.workers, mp_context=multiprocessing.get_context("spawn")) as ex:
        rows = []
        for i, r in enumerate(ex.map(one, jobs), 1):
            rows.append(r)
            print(f"[{i}/{len(jobs)}] {r['scenario']} {r['mode']} {r['rate_hz']:g} Hz: {r['outcome']} "
                  f"{r['unload_s']} s", flush=True)
    if a.rows:
        with open(a.rows, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)
    return report(rows, a)


def plot(rows, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for name in sorted({r["scenario"] for r in rows}):
        fast = sorted((r["rate_hz"], r["unload_s"]) for r in rows
                      if r["scenario"] == name and r["mode"] == "fast" and r["unload_s"] and r["controller"] == "proposed")
        paper = [r["unload_s"] for r in rows if r["scenario"] == name and r["mode"] == "paper" and r["unload_s"]
                 and r["controller"] == "proposed"]
        if not fast:
            continue
        line, = ax.plot([f[0] for f in fast], [f[1] for f in fast], "o-", label=name)
        if paper:
            ax.plot([5.0], [statistics.median(paper)], "s", color=line.get_color(), mfc="none")
    ax.set_xlabel("tracking (camera) rate, Hz  (squares: paper mode at 5 Hz)")
    ax.set_ylabel("unload time, s")
    ax.set_title("Fast mode: unload time vs tracking rate (bench/unload.py)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def report(rows, a) -> int:
    key = lambda r: (r["scenario"], r["seed"])  # noqa: E731
    paper = {key(r): r for r in rows if r["mode"] == "paper"}
    print(f"{'scenario':<15} {'seed':>4} {'mode':<5} {'Hz':>4} {'outcome':<10} {'unload s':>8} {'lower':>6} "
          f"{'align':>6} {'withdr':>6} {'drag mm':>7} {'rel°':>6} {'speedup':>7}")
    speedups: dict[float, list[float]] = {r: [] for r in a.rates}
    for r in rows:
        p = paper[key(r)]
        sp = None
        if r["mode"] == "fast" and r["unload_s"] and p["unload_s"] and r["controller"] == "proposed":
            sp = p["unload_s"] / r["unload_s"]
            speedups[r["rate_hz"]].append(sp)
        ph = r["phases"]
        print(f"{r['scenario']:<15} {r['seed']:>4} {r['mode']:<5} {r['rate_hz']:>4.0f} {r['outcome']:<10} "
              f"{r['unload_s'] if r['unload_s'] is not None else float('nan'):>8.2f} {ph['lowering']:>6.2f} "
              f"{ph['aligning']:>6.2f} {ph['withdrawing']:>6.2f} {r['drag_mm']:>7.1f} {r['final_true_rel_deg']:>6.2f} "
              f"{'' if sp is None else f'{sp:7.2f}'}")
    for r in rows:
        if r["halt_reason"]:
            print(f"  {r['scenario']} seed {r['seed']} {r['mode']} {r['rate_hz']:.0f} Hz: {r['outcome']}: {r['halt_reason']}")
    top = max(a.rates)
    fast_top = [r for r in rows if r["mode"] == "fast" and r["rate_hz"] == top and r["controller"] == "proposed"]
    s = speedups[top]
    summary = {
        "median_speedup": round(statistics.median(s), 3) if s else None,
        "min_speedup": round(min(s), 3) if s else None,
        "speedup_median_by_rate_hz": {f"{k:g}": (round(statistics.median(v), 3) if v else None) for k, v in speedups.items()},
        "drags_fast": sum(r["outcome"] == "dragged" for r in rows if r["mode"] == "fast" and r["controller"] == "proposed"),
        "drags_paper": sum(r["outcome"] == "dragged" for r in rows if r["mode"] == "paper" and r["controller"] == "proposed"),
        "unsafe_fast": sum(r["outcome"] == "unsafe" for r in rows if r["mode"] == "fast"),
        "max_abs_final_rel_deg_fast": round(max(abs(r["final_true_rel_deg"]) for r in fast_top), 3) if fast_top else None,
        "baselines": {f"{r['scenario']}/{r['mode']}/{r['rate_hz']:g}": r["outcome"] for r in rows if r["controller"] == "none"},
        "runs": len(rows),
        "fast_rate_hz": top,
    }
    if a.plot:
        plot(rows, a.plot)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
