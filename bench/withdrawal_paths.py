"""Do the withdrawal check's two registration paths agree on a resting pallet?

    MUJOCO_GL=egl .venv/bin/python bench/withdrawal_paths.py [scenario ...]

The withdrawal's anchor is the mean of the aligned estimates, registered around the
fork-carried prediction; the withdrawal's estimates are registered around the resting prior.
Each ALIGNING frame (pallet resting, fork still) is registered both ways here and the
difference along x of o printed, then the first withdrawal offsets from the prior (what the
check judges, with no zero). Not a speed benchmark: a measurement behind docs/controller.md.
The last line is JSON: per scenario, the x differences (mm) and the first offsets (mm).
"""

from __future__ import annotations

import json
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

from palletrack.config import load_config  # noqa: E402
from palletrack.control import results, withdrawal  # noqa: E402
from palletrack.control.command import Phase  # noqa: E402
from palletrack.experiments.runner import run_scenario  # noqa: E402


def main(argv: list[str]) -> int:
    scenarios = argv or ["paper-truck-3", "paper-truck-2"]
    out: dict[str, dict] = {}
    cur: dict[str, list[float]] = {}
    on_result, check = results.ResultHandling._on_result, withdrawal.WithdrawalMonitor.check_estimate

    def both_ways(self, info, now, r):  # the same resting frame, around the resting prior too
        est = r.estimate
        if self.phase is Phase.ALIGNING and est is not None and est.valid and r.job.prior_T_o_pallet is None:
            again = self.tracker.update(r.job.frame.points_C, r.job.state, prior_T_o_pallet=est.T_o_pallet)
            if again.valid:
                cur["paths_dx_mm"].append(round(1000 * float(again.T_o_pallet[0, 3] - est.T_o_pallet[0, 3]), 2))
        return on_result(self, info, now, r)

    def offsets(self, est, prior):
        if len(cur["first_offsets_mm"]) < 5:
            cur["first_offsets_mm"].append(round(1000 * float(est.T_o_pallet[0, 3] - prior[0, 3]), 2))
        return check(self, est, prior)

    results.ResultHandling._on_result = both_ways
    withdrawal.WithdrawalMonitor.check_estimate = offsets
    for name in scenarios:
        cur = out[name] = {"paths_dx_mm": [], "first_offsets_mm": []}
        rec = run_scenario(load_config(), name, extra_overrides=["tracker.num_threads=1"]).record
        cur["outcome"] = rec.outcome
        print(name, rec.outcome, cur, flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
