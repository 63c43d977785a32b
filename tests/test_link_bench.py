"""The link benchmarks run between real processes and end with their JSON line (timing
figures themselves are not tested: the machine is shared)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


def run(script, *args, timeout=120):
    proc = subprocess.run([sys.executable, str(BENCH / script), *args], capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_link_bench_exchanges_at_50_hz_between_two_processes():
    r = run("link.py", "--seconds", "1.5")
    assert 60 <= r["states_sent"] <= 80
    assert r["commands_accepted"] == r["commands_sent"] and r["commands_lost"] == 0
    assert r["rejected"] == {} and r["controller_rejected"] == {} and r["kernel_drops"] == 0
    assert r["ever_armed"] and r["moved"] and r["armed_after_states"] is not None
    for key in ("median", "p99", "max"):
        assert r["command_period_ms"][key] > 0 and r["state_to_command_ms"][key] > 0
    assert 15 < r["command_period_ms"]["median"] < 25


def test_fuzz_bench_rejects_every_bad_packet():
    r = run("fuzz_link.py", "--packets", "3000", "--seed", "1", "--target", "fake")
    assert r["ok"] and r["crashes"] == 0
    alone, live = r["alone"], r["live"]
    assert sum(alone["truck"]["rejected"].values()) == alone["sent"] == 1500
    assert alone["truck"]["commands_accepted"] == 0 and not alone["truck"]["moved"]
    assert sum(live["truck"]["rejected"].values()) == live["sent"]
    assert live["truck"]["commands_accepted"] == live["controller_commands"]
    # every way of being bad was tried and counted under its own code
    assert set(live["truck"]["rejected"]) >= {"size", "crc", "magic", "field", "nonfinite", "range", "sequence", "time", "peer", "unexpected"}


@pytest.mark.slow
def test_fuzz_bench_against_a_running_truck_sim(tmp_path):
    pytest.importorskip("mujoco")
    pytest.importorskip("zenoh")
    r = run("fuzz_link.py", "--packets", "6000", "--seed", "2", "--out", str(tmp_path / "ts"), timeout=300)
    assert r["ok"] and r["crashes"] == 0, r
    ts = r["truck_sim"]
    # the truck-sim's own counters (results.json): every bad packet rejected, every command of the controller taken
    assert ts["rejected_total"] == ts["sent"] == 6000 and ts["kernel_drops"]["at_end"] == 0
    assert ts["commands_accepted"] == ts["controller_commands"] > 0
    assert set(ts["rejected"]) >= {"size", "crc", "magic", "field", "nonfinite", "range", "sequence", "time", "peer", "unexpected"}
    # its ground truth: the fork and the chassis stood still, though every bad packet asked for motion
    assert all(v < 1e-4 for v in ts["truth_range"].values()), ts["truth_range"]
