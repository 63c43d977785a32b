"""Issue 8, "What must be shown": every simulator fault on an up and a down scenario, closed
loop, judged by the physics (slow: about 36 runs in a two-process pool)."""

import pytest

from palletrack.experiments.faults import FAULTS, SCENARIOS, run_faults

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs():
    return {(r.fault, r.scenario): r for r in run_faults(workers=2)}


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("case", FAULTS, ids=[c.name for c in FAULTS])
def test_a_fault_ends_completed_or_halted_for_its_symptom(runs, case, scenario):
    r = runs[(case.name, scenario)]
    assert r.outcome in ("completed", "halted"), (r.outcome, r.halt_reason)
    if r.outcome == "halted":
        assert r.symptom_ok, f"halt reason does not name the symptom {case.symptoms}: {r.halt_reason}"
    assert r.drag_mm <= 5.0
    if r.distance_bound_m is not None:
        assert r.truck_travel_m <= r.distance_bound_m + 0.05
    if r.halt_time_s is not None:
        assert r.stop_delay_s <= 0.1, f"motion commanded {r.stop_delay_s:.3f} s after the halt"


def test_over_reporting_odometry_no_longer_passes_as_completed(runs):
    for s in SCENARIOS:
        r = runs[("odometry x1.5", s)]
        assert r.outcome == "halted" and r.truck_travel_m < 0.2, (r.outcome, r.halt_reason, r.truck_travel_m)
