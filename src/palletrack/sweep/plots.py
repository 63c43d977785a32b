"""The sweep report's figures (matplotlib, Agg; the ``plots`` extra).

Angles on the x axes are ``slope_deg``: the surface's inclination with our pallet on it,
positive for a surface rising away from the truck ("up"), negative falling away ("down").
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..experiments.records import DRAG_LIMIT_M
from .outcomes import ordered_outcomes

__all__ = ["write_plots"]

_MARK = {
    "completed": dict(marker="o", color="0.6", s=12),
    "halted": dict(marker="x", color="tab:red", s=28),
    "timeout": dict(marker="s", color="tab:orange", s=22),
    "dragged": dict(marker="^", color="black", s=30),
    "unsafe": dict(marker="*", color="tab:purple", s=50),
    "error": dict(marker="D", color="tab:blue", s=22),
}


def _figure(w: float = 7.0, h: float = 4.2):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), layout="constrained")


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    return path


def _rec(row: Mapping, key: str):
    return (row.get("record") or {}).get(key)


def success_vs_angle(rows: Sequence[Mapping], path: Path) -> Path:
    """Completion rate per 1-degree slope bin, one line per load and controller (fault-free runs)."""
    fig = _figure()
    ax = fig.add_subplot()
    groups: dict[tuple[str, str], dict[int, list[bool]]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        if r["fault"] != "none":
            continue
        f = r["factors"]
        b = int(np.floor(f["slope_deg"]))
        groups[(f["load_kind"], r["controller"])][b].append(r["outcome"] == "completed")
    for (load, ctl), bins in sorted(groups.items()):
        xs = sorted(bins)
        ys = [100.0 * np.mean(bins[x]) for x in xs]
        ax.plot(np.asarray(xs) + 0.5, ys, marker="o", ls="-" if ctl.startswith("proposed") else "--", label=f"{load}, {ctl}")
    ax.set_xlabel("surface slope (deg, + up / - down), 1-deg bins")
    ax.set_ylabel("completed (%)")
    ax.set_ylim(-5, 105)
    ax.set_title("Completion vs surface angle (runs without faults)")
    ax.grid(alpha=0.3)
    if groups:
        ax.legend(fontsize=7, ncol=2)
    return _save(fig, path)


def drag_distribution(rows: Sequence[Mapping], path: Path) -> Path:
    limit_mm = DRAG_LIMIT_M * 1000.0
    fig = _figure()
    ax = fig.add_subplot()
    by_ctl: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        d = _rec(r, "drag_mm")
        if d is not None:
            by_ctl[r["controller"]].append(float(d))
    edges = np.concatenate([[0.0], np.geomspace(0.1, 1000.0, 25)])
    for ctl, ds in sorted(by_ctl.items()):
        ax.hist(np.clip(ds, 0.0, 999.0), bins=edges, histtype="step", lw=1.5, label=f"{ctl} ({len(ds)} runs)")
    ax.axvline(limit_mm, color="tab:red", ls=":", label=f"drag limit {limit_mm:g} mm")
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_xlim(0.0, 1000.0)
    ax.set_yscale("log")
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("drag during withdrawal (mm)")
    ax.set_ylabel("runs")
    ax.set_title("Drag distribution")
    ax.legend(fontsize=8)
    return _save(fig, path)


def unload_time_vs_angle(rows: Sequence[Mapping], path: Path) -> Path:
    fig = _figure()
    ax = fig.add_subplot()
    pts: dict[tuple[str, str], list[tuple[float, float]]] = defaultdict(list)
    for r in rows:
        t = _rec(r, "unload_time_s")
        if r["outcome"] == "completed" and t is not None:
            pts[(r["factors"]["load_kind"], r["controller"])].append((r["factors"]["slope_deg"], float(t)))
    for (load, ctl), p in sorted(pts.items()):
        a = np.asarray(p)
        ax.scatter(a[:, 0], a[:, 1], s=14, marker="o" if ctl.startswith("proposed") else "^", label=f"{load}, {ctl}", alpha=0.7)
    ax.set_xlabel("surface slope (deg, + up / - down)")
    ax.set_ylabel("unload time (s, simulated)")
    ax.set_title("Unload time of completed runs")
    ax.grid(alpha=0.3)
    if pts:
        ax.legend(fontsize=7)
    return _save(fig, path)


def proposed_outcome_map(rows: Sequence[Mapping], path: Path) -> Path:
    """Where the proposed controller halts: slope against fault, a marker per run's outcome."""
    prop = [r for r in rows if r["controller"].startswith("proposed")]
    faults = sorted({r["fault"] for r in prop}, key=lambda f: (f != "none", f))
    fig = _figure(8.0, max(3.0, 0.35 * len(faults) + 1.5))
    ax = fig.add_subplot()
    rng = np.random.default_rng(0)  # vertical jitter only, so markers do not hide each other
    for outcome in ordered_outcomes(r["outcome"] for r in prop):
        sel = [r for r in prop if r["outcome"] == outcome]
        if not sel:
            continue
        x = [r["factors"]["slope_deg"] for r in sel]
        y = np.array([faults.index(r["fault"]) for r in sel], dtype=float) + rng.uniform(-0.25, 0.25, len(sel))
        ax.scatter(x, y, label=f"{outcome} ({len(sel)})", **_MARK.get(outcome, dict(marker=".", color="k", s=12)))
    ranges = {tuple(r["factors"].get("tilt_range_deg") or ()) for r in prop} - {()}
    if len(ranges) == 1:  # the feasible slopes: -hi (down) .. -lo (up), see sweep.feasibility
        lo, hi = ranges.pop()
        for x in (-hi, -lo):
            ax.axvline(x, color="tab:red", ls=":", lw=1.0)
        ax.text(-lo, 0.98, "tilt range ", color="tab:red", fontsize=7, va="top", ha="right",
                transform=ax.get_xaxis_transform())
    ax.set_yticks(range(len(faults)))
    ax.set_yticklabels(faults, fontsize=7)
    ax.set_xlabel("surface slope (deg, + up / - down)")
    ax.set_title("Proposed controller: outcome by slope and fault")
    ax.grid(alpha=0.3)
    if prop:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save(fig, path)


def write_plots(rows: Sequence[Mapping], out: Path) -> list[Path]:
    out = Path(out)
    return [
        success_vs_angle(rows, out / "success_vs_angle.png"),
        drag_distribution(rows, out / "drag_distribution.png"),
        unload_time_vs_angle(rows, out / "unload_time_vs_angle.png"),
        proposed_outcome_map(rows, out / "proposed_outcomes.png"),
    ]
