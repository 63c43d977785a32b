"""End to end over loopback: ``palletrack truck-sim`` and ``palletrack run`` as two OS
processes, the UDP link between them (directly or through the fault-injecting proxy), the
depth camera over zenoh.

By default (CI, ``make test``), marked ``slow`` like the other closed-loop tests: paper-sim-1
completing and ``run`` killed with SIGKILL mid-descent, about 30 s at load 0.4 and 45 s at load 5
(docs/deploy.md, "What runs where"). With ``PALLETRACK_E2E=1`` also: ``run`` stopped with SIGTERM,
a 1 s link outage, paper-sim-1 through a lossy proxy, and ``run --record`` (bag replayed). With ``PALLETRACK_E2E_ALL=1`` also the
longer ones: paper-sim-3 in slow motion, two Table II conditions, paper-sim-2 with no tilt control,
receive stamps (about 2 minutes more here).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
import signal
import time

import pytest

pytest.importorskip("zenoh")
pytest.importorskip("mujoco")

from palletrack.deploy.loopback import Pair, start_pair  # noqa: E402
from palletrack.deploy.proxy import Faults  # noqa: E402
from palletrack.experiments.records import RunRecord  # noqa: E402

ALL = os.environ.get("PALLETRACK_E2E_ALL") == "1"
# Two real-time processes on a shared 2-core machine: two cases run by default (their timing
# margin is measured in docs/deploy.md); the others only when asked for.
opt_in = pytest.mark.skipif(
    not (ALL or os.environ.get("PALLETRACK_E2E") == "1"),
    reason="more end-to-end runs over loopback in real time: set PALLETRACK_E2E=1 (and PALLETRACK_E2E_ALL=1 for all)",
)
needs_all = pytest.mark.skipif(not ALL, reason="set PALLETRACK_E2E_ALL=1 for the longer end-to-end runs")


@pytest.fixture
def launch(tmp_path):
    """Start a truck-sim and a run against it (through a proxy when ``faults`` are given)."""
    pairs: list[Pair] = []

    def start(scenario: str, truck_args=(), run_args=(), faults: Faults | None = None, seed: int = 0) -> Pair:
        pair = start_pair(scenario, tmp_path / scenario, truck_args, ["--frame-stamp", "truck", *run_args], faults, seed)
        pairs.append(pair)
        return pair

    yield start
    for pair in pairs:
        pair.close()


def _launch_recording(launch, tmp_path) -> tuple[Pair, object]:
    """paper-sim-1 with ``run --record``; the pair and the bag's path."""
    pytest.importorskip("rosbags")
    bag_path = tmp_path / "live"
    return launch("paper-sim-1", run_args=["--record", str(bag_path)]), bag_path


def _assert_completed(pair: Pair, run_timeout: float = 240.0) -> dict:
    rc_run = pair.run.wait(run_timeout)
    rc_truck = pair.truck.wait(60)
    assert rc_run == 0, pair.logs()
    assert rc_truck == 0, pair.logs()
    res = pair.results()
    assert res["outcome"] == "completed", (res["halt_reason"], pair.logs())
    assert res["drag_mm"] <= 5.0, (res["drag_mm"], pair.logs())
    assert pair.run_summary()["outcome"] == "done", pair.logs()
    return res


@pytest.mark.slow
def test_paper_sim_1_completes_over_the_link(launch):
    pair = launch("paper-sim-1")
    res = _assert_completed(pair)
    ts, summary = res["truck_sim"], pair.run_summary()
    why = (ts, summary, pair.logs())
    # the keys of `palletrack simulate`'s records, from the truck's ground truth
    assert {f.name for f in dataclasses.fields(RunRecord)} <= set(res)
    assert res["episode"]["final_tip_clearance_m"] > 0.0, why  # the tips are out of the pallet
    assert ts["kept_up"] and ts["rate_factor"] == 1.0, why
    assert ts["watchdog_trips"] == [] and ts["rejected"] == {}, why
    # frames flowed (at load 10 the renderer skips a third of the 5 Hz frames)
    assert ts["camera"]["published"] >= 20, why
    assert summary["link_rejected"] == {} and summary["states_lost"] == 0, why
    # a late camera frame or state is rejected and counted, never used (not asserted: load-dependent)
    print([e for e in summary["events"] if "rejected" in e["event"]], summary["camera"], summary["period_ms"])
    print("truck tick lag", ts["tick_lag_ms"], "work", ts["tick_work_ms"], "limit", ts["max_lag_s"])


@pytest.mark.slow
def test_sigkill_mid_descent_trips_the_truck_watchdog(launch):
    pair = launch("paper-sim-1")
    pair.run.wait_for(r"\blowering\b", 120)
    time.sleep(1.5)
    if pair.run.p.poll() is not None and "halted: no usable camera frame" in pair.logs():
        # a machine too loaded for real time: the renderer fell behind, frames came late and
        # `run` stopped safely on its own before the kill (seen with a 2-worker sweep alongside:
        # "camera frame 0.643 s old"); the premise of this test, a live run, is not there
        pytest.skip("too loaded for real time: run halted on stale camera frames before the kill")
    assert pair.run.p.poll() is None, pair.logs()  # still lowering
    t_kill = time.monotonic()  # CLOCK_MONOTONIC: the truck-sim's clock at rate factor 1
    pair.run.p.send_signal(signal.SIGKILL)
    assert pair.truck.wait(60) == 0, pair.logs()
    res = pair.results()
    trips = res["truck_sim"]["watchdog_trips"]
    assert len(trips) == 1, pair.logs()
    trip = trips[0]
    # commands are stamped when the truck's loop reads them, at most one tick (20 ms) late
    assert trip["last_command_at"] <= t_kill + 0.025, (trip, t_kill)
    # lift and drive commanded to zero (tilt held) from this tick on
    assert trip["hold_applied_at"] - t_kill <= 0.25, (trip, t_kill)
    # the lift's lag (0.05 m/s for its 0.3 s time constant: 15 mm), no more; the chassis stands
    assert trip["fork_height_after_s"] - trip["fork_height_at_hold"] > -0.02, pair.logs()
    assert abs(trip["chassis_x_after_s"] - trip["chassis_x_at_hold"]) < 1e-3
    assert res["outcome"] == "halted" and "link lost" in res["halt_reason"], pair.logs()
    assert res["drag_mm"] == 0.0 and res["episode"]["truck_travel_m"] == 0.0
    print(trip, t_kill)


@pytest.mark.slow
@opt_in
def test_sigterm_sends_stop_commands_before_exiting(launch):
    pair = launch("paper-sim-1")
    pair.run.wait_for(r"\blowering\b", 120)
    time.sleep(1.0)
    pair.run.p.send_signal(signal.SIGTERM)
    assert pair.run.wait(30) == 128 + signal.SIGTERM, pair.logs()
    assert pair.run_summary()["reason"] == "SIGTERM received"
    assert pair.truck.wait(60) == 0, pair.logs()
    res = pair.results()
    # the truck heard the halt over the link: it stopped on the stop commands, not on its watchdog
    assert res["outcome"] == "halted" and "the controller halted" in res["halt_reason"], pair.logs()
    assert res["truck_sim"]["watchdog_trips"] == []
    assert res["drag_mm"] == 0.0


@pytest.mark.slow
@opt_in
def test_ctrl_c_stops_run_its_workers_and_closes_the_bag(launch, tmp_path):
    from palletrack.record.replay import RecordedBag

    pair, bag_path = _launch_recording(launch, tmp_path)
    pair.run.wait_for(r"\blowering\b", 120)
    time.sleep(1.0)
    pair.run.ctrl_c()  # the tracking and recording processes get it too
    assert pair.run.wait(30) == 128 + signal.SIGINT, pair.logs()
    assert pair.run_summary()["reason"] == "SIGINT received", pair.logs()
    assert any("recorded" in line for line in pair.run.err), pair.logs()
    assert pair.truck.wait(60) == 0, pair.logs()
    res = pair.results()
    assert res["outcome"] == "halted" and "the controller halted" in res["halt_reason"], pair.logs()
    assert res["truck_sim"]["watchdog_trips"] == [] and res["drag_mm"] == 0.0
    phases = [m.phase for _, m in RecordedBag(bag_path).topics["/palletrack/phase"]]
    assert phases[-1] == "halted" and "lowering" in phases


@pytest.mark.slow
@opt_in
def test_link_outage_stops_both_sides(launch):
    pair = launch("paper-sim-1", faults=Faults())
    pair.run.wait_for(r"\blowering\b", 120)
    time.sleep(1.0)
    pair.proxy.outage(1.0)
    assert pair.run.wait(60) == 1, pair.logs()
    assert "truck state stale" in pair.run_summary()["reason"]
    assert pair.truck.wait(60) == 0, pair.logs()
    res = pair.results()
    assert len(res["truck_sim"]["watchdog_trips"]) >= 1
    assert res["outcome"] == "halted" and res["halt_reason"]
    assert res["drag_mm"] == 0.0


@pytest.mark.slow
@opt_in
def test_lossy_link_completes_or_halts_with_a_reason_never_drags(launch):
    faults = Faults(drop=0.10, duplicate=0.05, reorder=0.05, delay_s=0.020, jitter_s=0.010)
    pair = launch("paper-sim-1", faults=faults, seed=1)
    rc_run = pair.run.wait(240)
    assert pair.truck.wait(60) == 0, pair.logs()
    res = pair.results()
    summary = pair.run_summary()
    assert res["drag_mm"] <= 5.0
    if rc_run == 0:
        assert res["outcome"] == "completed"
    else:
        assert rc_run == 1 and summary["reason"], pair.logs()
        assert res["outcome"] == "halted"
    counts = pair.proxy.counts
    assert counts["to_truck_dropped"] > 0 and counts["to_controller_duplicated"] > 0
    # duplicates and reordered datagrams are rejected by the stream rules, on both ends
    assert res["truck_sim"]["rejected"].get("sequence", 0) > 0
    assert summary["link_rejected"].get("sequence", 0) > 0


@pytest.mark.slow
@opt_in
def test_record_a_live_run_and_replay_it_identically(launch, tmp_path):
    from palletrack.record.replay import RecordedBag, replay_bag

    pair, bag_path = _launch_recording(launch, tmp_path)
    res = _assert_completed(pair)
    assert any("recorded" in line for line in pair.run.err), pair.logs()
    bag = RecordedBag(bag_path)
    n = {topic: len(msgs) for topic, msgs in bag.topics.items()}
    ts, summary = res["truck_sim"], pair.run_summary()
    # states: those received while the controller ran (truck-sim also sent some before and after)
    assert 0.9 * ts["states_sent"] < n["/truck/state"] <= ts["states_sent"], n
    # frames: those the loop took (each once), no more than the camera delivered
    assert 0.8 * summary["camera"]["delivered"] <= n["/camera/depth/image_raw"] <= summary["camera"]["delivered"], n
    assert n["/palletrack/estimate"] >= 10 and "/sim/truth" not in n
    # the tracker re-run on the recorded frames gives what the tracking process estimated then
    report = replay_bag(bag_path, workdir=tmp_path / "replay")
    s = report.summary()
    assert s["updates"] >= 10 and s["identical"], s


@pytest.mark.slow
@needs_all
@pytest.mark.parametrize("scenario", ["paper-truck-1", "paper-truck-2"])
def test_table_ii_conditions_complete_over_the_link(launch, scenario):
    _assert_completed(launch(scenario))


@pytest.mark.slow
@needs_all
def test_paper_sim_3_completes_in_slow_motion(launch):
    # the cabbage cage's 36 free bodies: physics alone ran at 0.8-1.07x real time here (load 7-1);
    # at 0.5 the truck-sim fell behind at load 8
    pair = launch("paper-sim-3", truck_args=["--rate-factor", "0.3"], run_args=["--rate-factor", "0.3"])
    res = _assert_completed(pair, run_timeout=600)
    assert res["truck_sim"]["rate_factor"] == 0.3


@pytest.mark.slow
@needs_all
def test_paper_sim_2_without_tilt_control_halts(launch):
    pair = launch("paper-sim-2", run_args=["--controller", "none"])
    assert pair.run.wait(240) == 1, pair.logs()
    assert "wedged" in pair.run_summary()["reason"]
    assert pair.truck.wait(60) == 0
    res = pair.results()
    assert res["outcome"] == "halted" and res["drag_mm"] == 0.0


@pytest.mark.slow
@needs_all
def test_receive_stamps_never_drag(tmp_path):
    # frames stamped on receipt arrive 100-300 ms after capture here: the withdrawal's
    # pallet-vs-odometry check may see the truck's travel in that time and halt; never a drag
    pair = start_pair("paper-sim-1", tmp_path / "recv", run_args=["--frame-stamp", "receive"])
    try:
        rc = pair.run.wait(240)
        assert pair.truck.wait(60) == 0, pair.logs()
        res = pair.results()
        assert res["drag_mm"] <= 5.0
        assert (rc, res["outcome"]) in ((0, "completed"), (1, "halted")), pair.logs()
    finally:
        pair.close()


#: the mast camera and a depth camera high on the chassis (issue 14's load check), both processes
MAST_GUARD = ["--config", str(Path(__file__).resolve().parents[1] / "src" / "palletrack" / "configs" / "mast-guard.yaml")]


@pytest.mark.slow
@opt_in
def test_two_cameras_over_the_link_unload_a_leaning_load_on_the_pallets_own_surfaces(launch, tmp_path):
    """tall-carton-lean (a 1.5 m carton leaning back 1 deg during the descent) with the guard
    camera's frames on their own topic: ``run`` bundles them with the mast camera's, the load
    check sees the load move and the estimates become fits of the pallet's own surfaces; the
    unload completes with the fork parallel to the pallet, not to the load (the simulator's
    truth); ``--record`` keeps both cameras' frames."""
    pytest.importorskip("rosbags")
    bag_path = tmp_path / "two"
    pair = launch("tall-carton-lean", truck_args=MAST_GUARD, run_args=[*MAST_GUARD, "--record", str(bag_path)])
    res = _assert_completed(pair)
    summary = pair.run_summary()
    why = (summary, pair.logs())
    assert res["drag_mm"] < 1.0 and abs(res["final_true_relative_tilt_deg"]) <= 0.25, why  # the mast alone: 0.94 deg
    assert any("the load moved on its pallet" in e["event"] for e in summary["events"]), why
    assert set(res["truck_sim"]["sensors"]) == {"mast", "guard"}, why
    t = summary["tracking"]
    assert t["pallet_surface_estimates"] >= 0.5 * t["estimates"] and t["max_load_shift_deg"] > 0.5, why
    from rosbags.highlevel import AnyReader

    with AnyReader([bag_path]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    # each camera's frames the loop took, each once (the last bundle may lack the guard's)
    assert counts["/camera/depth/image_raw"] >= 5 and abs(counts["/guard/depth/image_raw"] - counts["/camera/depth/image_raw"]) <= 1, counts


@pytest.mark.slow
@opt_in
def test_two_cameras_over_the_link_unload_a_tall_load(launch):
    pair = launch("tall-carton-1.2", truck_args=MAST_GUARD, run_args=MAST_GUARD)
    _assert_completed(pair)
    t = pair.run_summary()["tracking"]
    assert t["estimates"] > 50 and t["load_check_judged"] >= 0.9 * t["estimates"], t  # both cameras, nearly always
