"""Smoke sweeps with real simulations: short runs on the local pool and on a local Ray
instance, the same rows from both, a stored run re-run alone by its command, the report.

Short runs: a 320x288 camera, a pallet 2-4 cm above a floor of 0-3 deg, withdrawal at
0.3 m/s: about 6-7 s simulated, 2-8 s wall each on the 2-core machine.
"""

import json
import os
import shlex
import subprocess
import sys
import tempfile

import pytest

from palletrack.sweep.runner import comparable_row, run_sweep
from palletrack.sweep.spec import parse_spec
from palletrack.sweep.store import read_rows

pytestmark = pytest.mark.slow

SMOKE = """
version: 1
seed: 7
runs: 5
run_time_limit_s: 600
scenario: {fixed: flat-carton}
controller: {choice: [proposed, none]}
parameters:
  sim.surface.kind: {fixed: floor}
  sim.surface.direction: {choice: [up, down]}
  sim.floor.angle_deg: {uniform: [0.0, 3.0], digits: 2}
  sim.load.kind: {choice: [none, carton]}
  sim.initial.pallet_clearance_m: {uniform: [0.02, 0.04], digits: 3}
  camera.rate_hz: {choice: [5.0, 10.0]}
  camera.width_px: {fixed: 320}
  camera.height_px: {fixed: 288}
  tracker.num_points: {fixed: 3000}
  tracker.num_measured_points: {fixed: 2000}
  controller.withdraw_speed_m_s: {fixed: 0.3}
  sim.settle_s: {fixed: 1.0}
  sim.tracker_latency_s: {fixed: 0.05}
faults:
  tilt_bias:
    probability: 0.3
    set: {sim.faults.tilt_sensor_bias_deg: {uniform: [-0.5, 0.5], digits: 3}}
"""

PHYSICS_OUTCOMES = {"completed", "halted", "dragged", "timeout", "unsafe"}


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep_local")
    summary = run_sweep(parse_spec(SMOKE), out=out, workers=2)
    rows = sorted(read_rows(out)[0], key=lambda r: r["index"])
    return out, summary, rows


def test_local_smoke_sweep_stores_every_run_with_its_physics_outcome(local_sweep):
    out, summary, rows = local_sweep
    assert [r["index"] for r in rows] == list(range(5)) and summary.ran == 5
    for r in rows:
        assert r["outcome"] in PHYSICS_OUTCOMES, r["error"]
        assert r["record"]["outcome"] == r["outcome"] and r["feasible"]
        assert r["record"]["seed"] == r["seed"] and r["wall_time_s"] > 0
    assert {r["controller"] for r in rows} == {"proposed", "none"}


def test_a_stored_run_re_runs_alone_with_its_command(local_sweep, tmp_path):
    row = local_sweep[2][0]
    words = shlex.split(row["command"])
    env = dict(os.environ)
    while "=" in words[0]:  # VAR=value in front, as a shell would take it
        k, v = words.pop(0).split("=", 1)
        env[k] = v
    assert words[0] == "palletrack"
    argv = [sys.executable, "-m", "palletrack.cli", *words[1:], "--out", str(tmp_path), "--no-progress"]
    proc = subprocess.run(argv, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    alone = json.loads((tmp_path / "results.json").read_text())[0]
    drop = ("wall_time_s", "tracker_latency_median_ms")
    assert {k: v for k, v in alone.items() if k not in drop} == {k: v for k, v in row["record"].items() if k not in drop}


def test_report_of_the_smoke_sweep(local_sweep):
    from palletrack.sweep.report import write_report

    out, _, rows = local_sweep
    paths = write_report(out)
    names = {p.name for p in paths}
    assert {"report.md", "success_vs_angle.png", "drag_distribution.png", "unload_time_vs_angle.png",
            "proposed_outcomes.png"} <= names
    assert all(p.stat().st_size > 0 for p in paths)
    text = (out / "report.md").read_text()
    assert f"**{len(rows)} of 5 runs** stored" in text


@pytest.fixture
def local_ray(monkeypatch):
    ray = pytest.importorskip("ray", reason="the ray extra is not installed (pip install 'palletrack[ray]')")
    scratch = tempfile.mkdtemp(prefix="ptray", dir="/tmp")  # short: Ray's socket paths have a length limit
    monkeypatch.setenv("HOME", scratch)  # ray writes ~/.ray/auth_token
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(num_cpus=2, include_dashboard=False, _temp_dir=os.path.join(scratch, "t"), log_to_driver=False)
    yield ray
    ray.shutdown()


def test_ray_backend_gives_the_rows_of_the_local_pool(local_sweep, local_ray, tmp_path):
    summary = run_sweep(parse_spec(SMOKE), out=tmp_path, n=4, backend="ray")
    assert summary.ran == 4
    ray_rows = sorted(read_rows(tmp_path)[0], key=lambda r: r["index"])
    assert {r["backend"] for r in ray_rows} == {"ray"}
    assert [comparable_row(r) for r in ray_rows] == [comparable_row(r) for r in local_sweep[2][:4]]
