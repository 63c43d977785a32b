"""The sweep report's section on loads that lean on their pallet and the load check
(``tracker.load_check``, docs/tracker.md "The load check"): present when a run drew
``sim.load.carton.lean_deg`` or its load check judged an estimate.

Runs split into loads that ride their pallet (lean 0) and loads that lean. For the former
a halt by the load check is a false alarm; for the latter the check should halt the
descent (a lean during the withdrawal, once the pallet rests, changes nothing the fork
needs and may complete). Outcomes are the simulator's (drag from the pallet's motion);
"halted by the load check" is read from the controller's halt reason.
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
    return row.get("outcome") == "halted" and ("load: " in reason or "moved on the pallet" in reason)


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

    def line(label: str, rs: list[dict]) -> list[Any]:
        shifts = [s for r in rs if (s := _rec(r, "max_load_shift_deg")) is not None]
        return [label, len(rs), sum(r["outcome"] == "completed" for r in rs), sum(halted_by_load_check(r) for r in rs),
                sum(r["outcome"] == "halted" and not halted_by_load_check(r) for r in rs),
                sum(r["outcome"] == "dragged" for r in rs), sum((_rec(r, "load_check_judged") or 0) == 0 for r in rs),
                sum((_rec(r, "invalid_estimates") or 0) > 0 for r in rs),
                _fmt(statistics.median(shifts) if shifts else None), _fmt(max(shifts) if shifts else None)]

    out.append(table(["load", "runs", "completed", "halted by the load check", "halted, other reason", "dragged",
                      "never judged", "with invalid estimates", "max \\|load shift\\| (median of runs)",
                      "max \\|load shift\\| (worst run)"], [line("rides its pallet (lean 0)", rigid),
                                                           line("leans", leaning)]) + "\n")
    false_alarms = [r for r in rigid if halted_by_load_check(r)]
    out.append(f"### Load riding its pallet, halted by the load check ({len(false_alarms)})\n")
    out.append(run_list(false_alarms, [("max shift", lambda r: _fmt(_rec(r, "max_load_shift_deg"))),
                                       ("reason", lambda r: _rec(r, "halt_reason"))]) + "\n")
    missed = [r for r in leaning if not halted_by_load_check(r)]
    out.append(f"### Leaning load, not halted by the load check ({len(missed)})\n")
    out.append(run_list(missed, [
        ("lean", lambda r: f"{r['values'][_LEAN]:g}° from {r['values'].get('sim.load.carton.lean_start_s', '?')} s"),
        ("outcome", lambda r: r["outcome"]), ("judged", lambda r: _rec(r, "load_check_judged")),
        ("true / estimated relative tilt at the end", lambda r: f"{_fmt(_rec(r, 'final_true_relative_tilt_deg'))} / "
                                                               f"{_fmt(_rec(r, 'final_estimated_relative_tilt_deg'))}"),
        ("reason", lambda r: _rec(r, "halt_reason")),
    ]) + "\n")
    return "\n".join(out)
