"""The fault table of the README: every ``sim.faults.*`` key on an up and a down scenario.

    .venv/bin/python bench/faults.py [--workers 2]

Prints the Markdown table and ends with one JSON line (counts by outcome, worst stop delay).
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from palletrack.experiments.faults import fault_table, run_faults  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    runs = run_faults(workers=a.workers)
    print(fault_table(runs))
    counts: dict[str, int] = {}
    for r in runs:
        counts[r.outcome] = counts.get(r.outcome, 0) + 1
    delays = [r.stop_delay_s for r in runs if r.stop_delay_s is not None]
    print(json.dumps({"runs": len(runs), "outcomes": counts, "symptom_ok": sum(r.symptom_ok for r in runs),
                      "max_stop_delay_s": max(delays) if delays else None}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
