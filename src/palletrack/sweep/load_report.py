"""The sweep report's section on loads that lean on their pallet and the load check
(``tracker.load_check``, docs/tracker.md "The load check"): present when a run drew
``sim.load.carton.lean_deg`` or its load check judged an estimate.

Runs split into loads that ride their pallet (lean 0) and loads that lean. Where the joint
fit of pallet and load leans off the pallet's own surfaces, the estimates are fits of those
surfaces ("on the pallet's own surfaces": runs with such a valid estimate); a halt by the
load check is a frame the check could no longer judge after the load moved, or a wait for it
longer than ``controller.unjudged_timeout_s`` ("waited": runs whose fork stood still waiting
for the check to judge, ``load_check_wait_s``). Outcomes are the
simulator's (drag from the pallet's motion, the final relative tilt of fork and pallet);
"worst valid tilt error" is each run's worst valid estimate against the truth at its frame's
time; "halted by the load check" is read from the controller's halt reason.
"""

from __future__ import annotations

import statistics
from typing import Any, Mapping

__all__ = ["load_check_section", "halted_by_load_check"]

_LEAN = "sim.load.carton.lean_deg"


def _rec(row: Mapping[str, Any], key: str) -> Any:
    return (row.get("record") or {}).get(key)


def halted_by_load_check(row: Mapping[str, Any]) -> bool:
    """Whether the controller halted on the load check (its reason names it)."""
    reason = _rec(row, "halt_reason") or row.get("halt_reason") or ""
    return row.get("outcome") == "halted" and ("load: " in reason or "moved on the pallet" in reason
                                               or "the load check could not judge" in reason)


def _applies(rows: list[dict]) -> bool:
    return any(_LEAN in (r.get("values") or {}) or (_rec(r, "load_check_judged") or 0) > 0 for r in rows)


def _fmt(x: float | None, unit: str = "°") -> str:
    return "—" if x is None else f"{x:.2f}{unit}"


def load_check_section(rows: list[dict], table, run_list) -> str | None:
    """The section's Markdown, or None when no run involves the load check. ``table`` and
    ``run_list`` are the report's helpers (headers/rows; rows/columns)."""
    if not _applies(rows):
        return None
    done = [r for r in rows if r.get("record")]
    rigid = [r for r in done if not (r.get("values") or {}).get(_LEAN)]
    leaning = [r for r in done if (r.get("values") or {}).get(_LEAN)]
    out = ["## Loads that lean, and the load check\n", __doc__.split("\n\n", 1)[1].strip() + "\n"]

    def parallel(r: dict) -> bool:
        tilt = _rec(r, "final_true_relative_tilt_deg")
        return r["outcome"] == "completed" and tilt is not None and abs(tilt) <= 0.25

    def spread(rs: list[dict], key: str) -> list[str]:
        xs = [x for r in rs if (x := _rec(r, key)) is not None]
        return [_fmt(statistics.median(xs) if xs else None), _fmt(max(xs) if xs else None)]

    def waited(rs: list[dict]) -> list[Any]:
        xs = [x for r in rs if (x := _rec(r, "load_check_wait_s") or 0.0) > 0]
        return [len(xs), _fmt(statistics.median(xs) if xs else None, " s")]

    def line(label: str, rs: list[dict]) -> list[Any]:
        return [label, len(rs), sum(r["outcome"] == "completed" for r in rs), sum(parallel(r) for r in rs),
                sum((_rec(r, "pallet_surface_estimates") or 0) > 0 for r in rs), sum(halted_by_load_check(r) for r in rs),
                sum(r["outcome"] == "halted" and not halted_by_load_check(r) for r in rs),
                sum(r["outcome"] == "dragged" for r in rs), sum((_rec(r, "load_check_judged") or 0) == 0 for r in rs),
                *waited(rs), *spread(rs, "max_tilt_error_deg"),
                sum((_rec(r, "max_tilt_error_deg") or 0.0) > 0.25 for r in rs), *spread(rs, "max_load_shift_deg")]

    out.append(table(["load", "runs", "completed", "of them fork within 0.25° of the pallet", "on the pallet's own surfaces",
                      "halted by the load check", "halted, other reason", "dragged", "never judged", "waited for the check",
                      "wait (median of those)", "worst valid tilt error (median of runs)", "(worst run)", "runs with one > 0.25°",
                      "max \\|load shift\\| (median of runs)", "(worst run)"],
                     [line("rides its pallet (lean 0)", rigid), line("leans", leaning)]) + "\n")
    false_alarms = [r for r in rigid if halted_by_load_check(r)]
    out.append(f"### Load riding its pallet, halted by the load check ({len(false_alarms)})\n")
    out.append(run_list(false_alarms, [("max shift", lambda r: _fmt(_rec(r, "max_load_shift_deg"))),
                                       ("reason", lambda r: _rec(r, "halt_reason"))]) + "\n")
    off = [r for r in done if (_rec(r, "max_tilt_error_deg") or 0.0) > 0.25]
    out.append(f"### A valid estimate more than 0.25° off ({len(off)})\n")
    out.append(run_list(off, [
        ("lean", lambda r: f"{(r.get('values') or {}).get(_LEAN, 0.0):g}°"), ("worst error", lambda r: _fmt(_rec(r, "max_tilt_error_deg"))),
        ("on the pallet's own surfaces", lambda r: _rec(r, "pallet_surface_estimates")), ("outcome", lambda r: r["outcome"]),
    ]) + "\n")
    missed = [r for r in leaning if not parallel(r)]
    out.append(f"### Leaning load, not unloaded with the fork parallel to the pallet ({len(missed)})\n")
    out.append(run_list(missed, [
        ("lean", lambda r: f"{r['values'][_LEAN]:g}° from {r['values'].get('sim.load.carton.lean_start_s', '?')} s"),
        ("outcome", lambda r: r["outcome"]), ("judged", lambda r: _rec(r, "load_check_judged")),
        ("true / estimated relative tilt at the end", lambda r: f"{_fmt(_rec(r, 'final_true_relative_tilt_deg'))} / "
                                                               f"{_fmt(_rec(r, 'final_estimated_relative_tilt_deg'))}"),
        ("reason", lambda r: _rec(r, "halt_reason")),
    ]) + "\n")
    return "\n".join(out)
