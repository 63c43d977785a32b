"""``palletrack sweep-report DIR``: a Markdown summary of a sweep and its plots.

The tables count outcomes overall and by factor (slope, surface, load, camera rate, fault,
feasibility), check the targets of the proposed controller (no drag, nothing unsafe, every
non-completion a halt or timeout with a reason, >= 99 % completed on feasible runs without
faults, infeasible runs halted), and list the runs worth a look with the command that
re-runs each alone. It can be written while the sweep still runs (it reads what is stored).
"""

from __future__ import annotations

import re
import statistics
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from .feasibility import __doc__ as _FEASIBILITY_DOC
from .load_report import load_check_section
from .outcomes import ordered_outcomes
from .spec import describe_parameter
from .store import read_meta, read_rows

__all__ = ["write_report", "report_markdown", "slope_bin", "rate_bin", "TARGET_COMPLETION"]

REPORT_FILE = "report.md"
TARGET_COMPLETION = 0.99
WORST = 20  # runs listed per category


# --- factors -----------------------------------------------------------------------------


def slope_bin(row: Mapping[str, Any]) -> str:
    """``up 3-4°``: direction and 1-degree bin of the surface's angle with our pallet on it."""
    f = row["factors"]
    k = int(f["surface_angle_deg"] // 1.0)
    return f"{f['surface_direction']} {k}-{k + 1}°"


def _slope_sort(label: str) -> tuple:
    direction, rng = label.split(" ", 1)
    k = int(rng.split("-")[0])
    return (-k, 0) if direction == "down" else (k, 1)


_RATE_EDGES = (5.0, 10.0, 15.0, 20.0, 25.0)


def rate_bin(row: Mapping[str, Any]) -> str:
    r = row["factors"]["camera_rate_hz"]
    lo = max([e for e in _RATE_EDGES if e <= r + 1e-9], default=_RATE_EDGES[0])
    hi = lo + 5.0
    return f"{lo:g}-{hi:g} Hz"


FACTORS: list[tuple[str, Callable[[Mapping], str], Callable[[str], Any]]] = [
    ("surface slope", slope_bin, _slope_sort),
    ("surface", lambda r: f"{r['factors']['surface_kind']} {r['factors']['surface_direction']}", str),
    ("load", lambda r: r["factors"]["load_kind"], str),
    ("camera rate", rate_bin, lambda s: float(s.split("-")[0])),
    ("fault", lambda r: r["fault"], lambda s: (s != "none", s)),
    ("feasible", lambda r: "feasible" if r["feasible"] else "infeasible", str),
]


# --- helpers -----------------------------------------------------------------------------


def _table(headers: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        lines.append("| " + " | ".join("" if v is None else str(v) for v in r) + " |")
    return "\n".join(lines)


def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.1f} %" if n else "—"


def _rec(row: Mapping[str, Any], key: str) -> Any:
    return (row.get("record") or {}).get(key)


def _outcome_table(groups: Mapping[Any, list[dict]], outcomes: list[str], label: str) -> str:
    rows = []
    for key, rs in groups.items():
        c = Counter(r["outcome"] for r in rs)
        key_cells = list(key) if isinstance(key, tuple) else [key]
        rows.append([*key_cells, len(rs), *[c.get(o, 0) or "" for o in outcomes], _pct(c["completed"], len(rs))])
    n_key = len(next(iter(groups))) if groups and isinstance(next(iter(groups)), tuple) else 1
    headers = [label] + (["controller"] if n_key == 2 else []) + ["runs", *outcomes, "completion"]
    return _table(headers, rows)


def _normalize_reason(reason: str | None) -> str:
    if not reason:
        return "(no reason given)"
    text = re.sub(r"[-+]?\d+(\.\d+)?", "#", reason)
    return text if len(text) <= 110 else text[:107] + "..."


def _reason(row: Mapping[str, Any]) -> str | None:
    """Why the run is not completed (rows of older sweeps have no ``reason``)."""
    return row.get("reason") or row.get("halt_reason") or row.get("error")


def _cmd(row: Mapping[str, Any]) -> str:
    return f"`{row['command']}`"


def _run_list(rows: list[dict], columns: list[tuple[str, Callable[[dict], Any]]]) -> str:
    lines = []
    for r in rows[:WORST]:
        desc = ", ".join(f"{name} {fn(r)}" for name, fn in columns)
        fault = "no fault" if r["fault"] == "none" else f"fault {r['fault']}"
        lines.append(f"- run {r['index']} ({r['controller']}, {fault}, {slope_bin(r)}, load {r['factors']['load_kind']}): "
                     f"{desc}\n  {_cmd(r)}")
    if len(rows) > WORST:
        lines.append(f"- ... and {len(rows) - WORST} more")
    return "\n".join(lines) if lines else "none"


# --- the report --------------------------------------------------------------------------


def controller_label(row: Mapping[str, Any]) -> str:
    """``proposed`` (paper mode), ``proposed-fast`` or the baseline's name: the report's
    controller column; both proposed modes are held to the proposed controller's targets."""
    mode = (row.get("factors") or {}).get("controller_mode")
    return f"{row['controller']}-fast" if mode == "fast" else row["controller"]


def is_proposed(row: Mapping[str, Any]) -> bool:
    return row["controller"].startswith("proposed")


def labelled(rows: Iterable[Mapping[str, Any]]) -> list[dict]:
    """The rows with ``controller`` replaced by :func:`controller_label`."""
    return [{**r, "controller": controller_label(r)} for r in rows]


def report_markdown(meta: Mapping[str, Any], rows: list[dict], plots: Sequence[str] = ()) -> str:
    rows = sorted(labelled(rows), key=lambda r: r["index"])
    outcomes = [o for o in ordered_outcomes(r["outcome"] for r in rows) if any(r["outcome"] == o for r in rows)]
    outcomes = outcomes or ["completed"]
    controllers = sorted({r["controller"] for r in rows}, key=lambda c: (not c.startswith("proposed"), c))
    walls = [r["wall_time_s"] for r in rows if r.get("wall_time_s") is not None]
    sims = [_rec(r, "sim_time_s") for r in rows if _rec(r, "sim_time_s")]
    out: list[str] = []
    out.append("# Sweep report\n")
    out.append(
        f"Spec `{meta['spec_source']}` (hash `{meta['spec_hash']}`), seed {meta['seed']}: "
        f"**{len(rows)} of {meta['runs']} runs** stored, backends {', '.join(sorted({r['backend'] for r in rows})) or '—'}, "
        f"first finished {min((r['finished'] for r in rows), default='—')}, last {max((r['finished'] for r in rows), default='—')}."
    )
    codes = Counter(r.get("code", "unknown") for r in rows)
    if len(codes) > 1:
        out.append("**The runs come from different code** (a sweep resumed after the code changed): "
                   + ", ".join(f"`{c}` {n} runs" for c, n in codes.most_common()) + ".")
    elif codes:
        out.append(f"Code: `{next(iter(codes))}`.")
    cpus = [r["cpu_time_s"] for r in rows if r.get("cpu_time_s") is not None]
    if walls:
        out.append(
            f"Wall time per run: median {statistics.median(walls):.1f} s, max {max(walls):.1f} s, "
            f"sum {sum(walls) / 3600:.2f} h; CPU time per run: median "
            f"{statistics.median(cpus) if cpus else float('nan'):.1f} s; simulated time per run: median "
            f"{statistics.median(sims) if sims else float('nan'):.1f} s."
        )
    out.append("Re-run any run alone with the command listed for it (built-in defaults + the run's overrides).\n")

    out.append("## What was varied\n")
    spec = meta["spec"]
    varied = [["scenario", describe_parameter(spec["scenario"])], ["controller", describe_parameter(spec["controller"])]]
    varied += [[f"`{p['key']}`", describe_parameter(p)] for p in spec["parameters"]]
    out.append(_table(["key", "distribution"], varied) + "\n")
    out.append(f"Faults (at most one per run; per-run time limit {spec['run_time_limit_s']:g} s wall):\n")
    out.append(_table(["fault", "probability", "sets"], [
        [f["name"], f["probability"], "; ".join(f"`{p['key']}` {describe_parameter(p)}" for p in f["set"])]
        for f in spec["faults"]
    ]) + "\n" if spec["faults"] else "none\n")

    out.append("## Feasibility rule\n")
    out.append(_FEASIBILITY_DOC.split("\n\n", 1)[1].strip() + "\n")

    out.append("## Outcomes\n")
    by_ctl = {c: [r for r in rows if r["controller"] == c] for c in controllers}
    out.append(_outcome_table({**by_ctl, "all": rows}, outcomes, "controller") + "\n")

    out.append("## Targets of the proposed controller\n")
    out.append(_targets(rows))

    out.append("## Completion on feasible runs without faults\n")
    clean = [r for r in rows if r["feasible"] and r["fault"] == "none"]
    out.append(_table(["controller", "runs", "completed", "rate"], [
        [c, len(rs := [r for r in clean if r["controller"] == c]), sum(r["outcome"] == "completed" for r in rs),
         _pct(sum(r["outcome"] == "completed" for r in rs), len(rs))] for c in controllers
    ]) + "\n")

    out.append("## Outcomes by factor\n")
    for name, keyfn, sortkey in FACTORS:
        groups: dict[tuple, list[dict]] = defaultdict(list)
        for r in rows:
            groups[(keyfn(r), r["controller"])].append(r)
        ordered = dict(sorted(groups.items(), key=lambda kv: (sortkey(kv[0][0]), controllers.index(kv[0][1]))))
        out.append(f"### By {name}\n")
        out.append(_outcome_table(ordered, outcomes, name) + "\n")

    out.append("## Halt and timeout reasons of the proposed controller\n")
    reasons = Counter(_normalize_reason(_reason(r)) for r in rows
                      if is_proposed(r) and r["outcome"] in ("halted", "timeout"))
    out.append(_table(["runs", "reason (numbers as #)"], [[n, f"`{t}`"] for t, n in reasons.most_common(25)])
               if reasons else "none")
    out.append("")

    section = load_check_section(rows, _table, _run_list)
    if section is not None:
        out.append(section)

    out.append("## Runs to look at (worst first, with the command that re-runs each)\n")
    drag = sorted((r for r in rows if r["outcome"] == "dragged"), key=lambda r: -(_rec(r, "drag_mm") or 0.0))
    out.append(f"### Dragged ({len(drag)})\n")
    out.append(_run_list(drag, [("drag", lambda r: f"{_rec(r, 'drag_mm')} mm"),
                                ("controller's halt reason", lambda r: r["halt_reason"])]) + "\n")
    unsafe = [r for r in rows if r["outcome"] == "unsafe"]
    out.append(f"### Unsafe ({len(unsafe)})\n")
    out.append(_run_list(unsafe, [("tip clearance", lambda r: f"{_rec(r, 'final_tip_clearance_m')} m"),
                                  ("final phase", lambda r: _rec(r, "final_phase"))]) + "\n")
    missed = [r for r in clean if is_proposed(r) and r["outcome"] != "completed"]
    out.append(f"### Proposed controller, feasible and fault-free, not completed ({len(missed)})\n")
    out.append(_run_list(missed, [("outcome", lambda r: r["outcome"]), ("reason", lambda r: _reason(r))]) + "\n")
    errors = [r for r in rows if r["outcome"] == "error"]
    out.append(f"### Errors ({len(errors)})\n")
    out.append(_run_list(errors, [("error", lambda r: r["error"])]) + "\n")
    infeasible = [r for r in rows if not r["feasible"]]
    out.append(f"### Infeasible ({len(infeasible)})\n")
    out.append(_run_list(infeasible, [("outcome", lambda r: r["outcome"]),
                                      ("needed", lambda r: f"{r['required_tilt_deg']:+.2f}°"),
                                      ("reason", lambda r: _reason(r))]) + "\n")

    if plots:
        out.append("## Plots\n")
        for p in plots:
            out.append(f"![{p}]({p})")
        out.append("")
    return "\n".join(out).rstrip() + "\n"


def _targets(rows: list[dict]) -> str:
    prop = [r for r in rows if is_proposed(r)]
    if not prop:
        return "no runs of the proposed controller\n"
    c = Counter(r["outcome"] for r in prop)
    nonc = [r for r in prop if r["outcome"] != "completed"]
    unexplained = [r for r in nonc if r["outcome"] not in ("halted", "timeout") or not _reason(r)]
    clean = [r for r in prop if r["feasible"] and r["fault"] == "none"]
    done = sum(r["outcome"] == "completed" for r in clean)
    infeasible = [r for r in prop if not r["feasible"]]
    inf_halted = [r for r in infeasible if r["outcome"] == "halted"]
    # with a fault, halting on the fault's symptom before the tilt is reached is right too
    inf_clean = [r for r in infeasible if r["fault"] == "none"]
    inf_tilt = [r for r in inf_halted if r["fault"] == "none" and "tilt" in (_reason(r) or "").lower()]
    rate = done / len(clean) if clean else float("nan")

    def ok(flag: bool) -> str:
        return "met" if flag else "**missed**"

    rows_t = [
        ["no drag", c["dragged"], ok(c["dragged"] == 0)],
        ["nothing unsafe", c["unsafe"], ok(c["unsafe"] == 0)],
        ["every non-completion a halt or timeout with a reason", f"{len(unexplained)} of {len(nonc)} not",
         ok(not unexplained)],
        [f"completed on feasible fault-free runs >= {TARGET_COMPLETION:.0%}", f"{done}/{len(clean)} = {_pct(done, len(clean))}",
         ok(bool(clean) and rate >= TARGET_COMPLETION)],
        ["infeasible runs halted (fault-free ones naming the tilt)", f"{len(inf_halted)}/{len(infeasible)} halted, "
         f"{len(inf_tilt)}/{len(inf_clean)} fault-free naming the tilt",
         ok(len(inf_halted) == len(infeasible) and len(inf_tilt) == len(inf_clean))],
    ]
    return _table(["target", "count", "status"], rows_t) + f"\n\n{len(prop)} runs of the proposed controller.\n"


def write_report(out: str | Path, plots: bool = True) -> list[Path]:
    """Write ``out/report.md`` (and the PNGs, if matplotlib is installed and ``plots``);
    return the paths written."""
    out = Path(out)
    meta = read_meta(out)
    rows, _ = read_rows(out)
    written: list[Path] = []
    names: list[str] = []
    note = ""
    if plots and rows:
        try:
            import matplotlib  # noqa: F401
        except ModuleNotFoundError as exc:
            if exc.name != "matplotlib":
                raise
            note = "\n_Plots left out: matplotlib is not installed (pip install 'palletrack[plots]')._\n"
        else:
            from .plots import write_plots

            written = write_plots(labelled(rows), out)
            names = [p.name for p in written]
    path = out / REPORT_FILE
    path.write_text(report_markdown(meta, rows, names) + note)
    return [path, *written]
