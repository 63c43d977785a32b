"""palletrack.sweep without real simulations: store, resume, backends' error rows, CLI,
report (the spec and draws: test_sweep_spec.py). The runs here are module-level fakes (the
spawned workers import this module)."""

import argparse
import json
import os
import time
from dataclasses import replace

import pytest

from palletrack.sweep.errors import SweepError
from palletrack.sweep.runner import run_sweep
from palletrack.sweep.sampling import draw_run
from palletrack.sweep.spec import parse_spec
from palletrack.sweep.store import ResultsStore, read_rows

MINI = """
version: 1
seed: 3
runs: 6
run_time_limit_s: 30
scenario: {fixed: flat-carton}
controller: {choice: [proposed, none]}
parameters:
  sim.surface.direction: {choice: [up, down]}
  sim.floor.angle_deg: {uniform: [0.0, 6.0], digits: 2}
faults:
  tilt_bias:
    probability: 0.5
    set: {sim.faults.tilt_sensor_bias_deg: {uniform: [-1.0, 1.0], digits: 3}}
"""


if os.environ.get("SWEEP_TEST_BREAK_WORKER_IMPORT"):  # see the last test
    raise ImportError("this worker cannot import the test module")


def mini(**changes):
    return replace(parse_spec(MINI), **changes)


# --- fake runs (module level: picklable for the spawned workers) -------------------------


def fake_run(task):
    return {"outcome": ["completed", "halted", "dragged"][task.index % 3], "halt_reason": f"reason {task.index}",
            "drag_mm": 9.0 if task.index % 3 == 2 else 0.0, "unload_time_s": 10.0 + task.index, "sim_time_s": 12.0}


def raising_run(task):
    if task.index == 1:
        raise RuntimeError(f"tracker exploded in run {task.index}")
    return fake_run(task)


def hanging_run(task):
    if task.index == 1:
        time.sleep(120)
    return fake_run(task)


def dying_run(task):
    if task.index == 1:
        os._exit(7)
    return fake_run(task)


# --- store, resume -----------------------------------------------------------------------


def test_torn_last_line_is_cut_off_on_resume(tmp_path):
    spec = mini()
    store = ResultsStore(tmp_path)
    store.open(spec, 6, resume=False)
    store.append({"index": 0, "spec_hash": spec.hash, "outcome": "completed"})
    store.close()
    with open(tmp_path / "runs.jsonl", "a") as f:
        f.write('{"index": 1, "spec_ha')  # killed mid-write
    assert [r["index"] for r in read_rows(tmp_path)[0]] == [0]
    store = ResultsStore(tmp_path)
    assert [r["index"] for r in store.open(spec, 6, resume=True)] == [0]
    store.append({"index": 1, "spec_hash": spec.hash, "outcome": "halted"})
    store.close()
    assert [json.loads(line)["index"] for line in (tmp_path / "runs.jsonl").read_text().splitlines()] == [0, 1]


class _Interrupt:
    """A progress sink that interrupts the sweep after ``after`` rows (like Ctrl-C)."""

    def __init__(self, after):
        self.after, self.seen = after, 0

    def start(self, total, done, counts):
        self.total, self.done = total, done

    def update(self, row, counts):
        self.seen += 1
        if self.seen == self.after:
            raise KeyboardInterrupt

    def close(self):
        pass


def test_resume_after_an_interruption_runs_only_the_rest(tmp_path):
    spec = mini()
    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out=tmp_path, workers=2, run_fn=fake_run, progress=_Interrupt(after=2))
    first = (tmp_path / "runs.jsonl").read_bytes()
    assert len(read_rows(tmp_path)[0]) == 2
    bar = _Interrupt(after=99)
    s = run_sweep(spec, out=tmp_path, workers=2, run_fn=fake_run, resume=True, progress=bar)
    assert (s.done_before, s.ran, bar.done, bar.total) == (2, 4, 2, 6)
    rows, _ = read_rows(tmp_path)  # raises if a run is stored twice
    assert sorted(r["index"] for r in rows) == list(range(6))
    assert (tmp_path / "runs.jsonl").read_bytes().startswith(first)  # finished runs untouched
    # a larger --n extends the same sweep
    s = run_sweep(spec, out=tmp_path, n=8, workers=2, run_fn=fake_run, resume=True)
    assert (s.done_before, s.ran) == (6, 2)
    assert json.loads((tmp_path / "sweep.json").read_text())["runs"] == 8


def test_resume_refuses_a_changed_spec_and_a_fresh_start_refuses_a_used_dir(tmp_path):
    run_sweep(mini(), out=tmp_path, n=2, workers=1, run_fn=fake_run)
    with pytest.raises(SweepError, match="--resume: the spec differs"):
        run_sweep(parse_spec(MINI.replace("[0.0, 6.0]", "[0.0, 5.0]")), out=tmp_path, resume=True, run_fn=fake_run)
    with pytest.raises(SweepError, match="seed 9 vs 3"):
        run_sweep(mini(), out=tmp_path, resume=True, seed=9, run_fn=fake_run)
    with pytest.raises(SweepError, match="already holds a sweep .*pass --resume"):
        run_sweep(mini(), out=tmp_path, run_fn=fake_run)


# --- error rows --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "run_fn, limit, error",
    [
        (raising_run, 30.0, "RuntimeError: tracker exploded in run 1"),
        (hanging_run, 8.0, "exceeded the per-run time limit of 8 s (killed)"),
        (dying_run, 30.0, "worker process died (exit code 7)"),
    ],
)
def test_a_failing_run_is_an_error_row_and_the_sweep_goes_on(tmp_path, run_fn, limit, error):
    t0 = time.monotonic()
    s = run_sweep(mini(run_time_limit_s=limit), out=tmp_path, n=4, workers=2, run_fn=run_fn)
    rows = {r["index"]: r for r in read_rows(tmp_path)[0]}
    assert sorted(rows) == [0, 1, 2, 3] and s.counts["error"] == 1
    assert rows[1]["outcome"] == "error" and rows[1]["error"] == error and rows[1]["record"] is None
    assert rows[1]["command"].startswith("MUJOCO_GL=egl palletrack simulate flat-carton --controller ")
    assert [rows[i]["outcome"] for i in (0, 2, 3)] == ["completed", "dragged", "completed"]
    if run_fn is raising_run:
        assert "Traceback" in rows[1]["traceback"] and "raising_run" in rows[1]["traceback"]
    if run_fn is hanging_run:
        assert limit <= rows[1]["wall_time_s"] < limit + 10.0
        assert time.monotonic() - t0 < 60.0  # the hung worker was killed, not waited for


def test_unknown_backend_and_missing_ray_are_one_line_errors(tmp_path, monkeypatch):
    import builtins

    with pytest.raises(SweepError, match="unknown backend 'dask'"):
        run_sweep(mini(), out=tmp_path, backend="dask")
    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ModuleNotFoundError("No module named 'ray'", name="ray")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(SweepError, match=r"^the ray backend needs ray, not installed: pip install 'palletrack\[ray\]'$"):
        run_sweep(mini(), out=tmp_path, backend="ray")
    assert not (tmp_path / "sweep.json").exists()


# --- CLI and report ----------------------------------------------------------------------


def _parser():
    from palletrack.sweep.cli import add_sweep_parsers

    parser = argparse.ArgumentParser(prog="palletrack")
    add_sweep_parsers(parser.add_subparsers(dest="command", required=True))
    return parser


def test_cli_parses_sweep_and_report():
    a = _parser().parse_args(["sweep", "my.yaml", "--n", "12", "--workers", "3", "--backend", "ray",
                              "--address", "auto", "--out", "o", "--resume", "--seed", "5"])
    assert (str(a.spec), a.n, a.workers, a.backend, a.address, str(a.out), a.resume, a.seed) == (
        "my.yaml", 12, 3, "ray", "auto", "o", True, 5)
    a = _parser().parse_args(["sweep"])
    assert a.spec is None and a.backend == "local" and not a.resume
    a = _parser().parse_args(["sweep-report", "o"])
    assert str(a.dir) == "o" and a.func.__name__ == "cmd_sweep_report"


def test_cli_reports_a_bad_spec_and_a_missing_sweep_on_one_line(tmp_path):
    from palletrack.cli import CommandError

    bad = tmp_path / "bad.yaml"
    bad.write_text(MINI.replace("sim.floor.angle_deg", "sim.floor.slope_deg"))
    a = _parser().parse_args(["sweep", str(bad), "--out", str(tmp_path / "o"), "--no-progress"])
    with pytest.raises(CommandError, match="parameters.sim.floor.slope_deg: not a config key"):
        a.func(a)
    a = _parser().parse_args(["sweep-report", str(tmp_path / "nothing")])
    with pytest.raises(CommandError, match="no sweep here"):
        a.func(a)


def test_report_counts_targets_and_rerun_commands(tmp_path, capsys):
    run_sweep(mini(), out=tmp_path, workers=2, run_fn=raising_run)
    a = _parser().parse_args(["sweep-report", str(tmp_path), "--no-plots"])
    assert a.func(a) == 0
    text = (tmp_path / "report.md").read_text()
    rows = {r["index"]: r for r in read_rows(tmp_path)[0]}
    n_prop = sum(r["controller"] == "proposed" for r in rows.values())
    assert "| all | 6 | 2 | 1 | 2 | 1 | 33.3 % |" in text  # completed, halted, dragged, error
    assert f"{n_prop} runs of the proposed controller" in text
    for r in rows.values():
        if r["outcome"] in ("dragged", "error"):
            assert f"`{r['command']}`" in text
    assert "RuntimeError: tracker exploded in run 1" in text
    assert "### By surface slope" in text and "### By fault" in text and "### By camera rate" in text
    assert "wrote" in capsys.readouterr().out


def test_a_worker_that_cannot_start_stops_the_sweep_without_error_rows(tmp_path, monkeypatch):
    # the spawned worker imports this module to unpickle the run function: make that fail there
    monkeypatch.setenv("SWEEP_TEST_BREAK_WORKER_IMPORT", "1")
    with pytest.raises(SweepError, match=r"a worker process could not start a run: worker process died \(exit code 1\)"):
        run_sweep(mini(), out=tmp_path, n=4, workers=2, run_fn=fake_run)
    assert read_rows(tmp_path)[0] == []


def always_raising_run(task):
    raise ValueError("the simulator is broken for everyone")


def test_many_identical_errors_stop_the_sweep_and_retry_errors_runs_them_again(tmp_path):
    from palletrack.sweep.runner import MAX_SAME_ERRORS

    with pytest.raises(SweepError, match=f"{MAX_SAME_ERRORS} runs in a row failed with: ValueError: the simulator"):
        run_sweep(mini(), out=tmp_path, n=MAX_SAME_ERRORS + 4, workers=2, run_fn=always_raising_run)
    assert len(read_rows(tmp_path)[0]) == MAX_SAME_ERRORS
    with pytest.raises(SweepError, match="--retry-errors continues a sweep: it needs --resume"):
        run_sweep(mini(), out=tmp_path / "other", retry_errors=True, run_fn=fake_run)
    s = run_sweep(mini(), out=tmp_path, n=MAX_SAME_ERRORS + 4, workers=2, run_fn=fake_run, resume=True,
                  retry_errors=True)
    assert (s.done_before, s.ran) == (0, MAX_SAME_ERRORS + 4)
    rows = read_rows(tmp_path)[0]
    assert sorted(r["index"] for r in rows) == list(range(MAX_SAME_ERRORS + 4))
    assert "error" not in {r["outcome"] for r in rows}
    (aside,) = tmp_path.glob("errors-*.jsonl")
    assert len(aside.read_text().splitlines()) == MAX_SAME_ERRORS


def test_report_lists_the_fast_mode_apart_and_holds_it_to_the_proposed_targets(tmp_path):
    from palletrack.sweep.report import report_markdown
    from palletrack.sweep.store import read_meta

    run_sweep(mini(), out=tmp_path, n=1, workers=1, run_fn=fake_run)
    template = read_rows(tmp_path)[0][0]

    def row(index, controller, mode, outcome):
        factors = {**template["factors"], "controller_mode": mode}
        return {**template, "index": index, "controller": controller, "outcome": outcome, "fault": "none",
                "feasible": True, "factors": factors}

    rows = [row(0, "proposed", "paper", "completed"), row(1, "proposed", "fast", "dragged"),
            row(2, "none", None, "dragged")]
    text = report_markdown(read_meta(tmp_path), rows)
    assert "| proposed-fast |" in text and "| proposed |" in text
    # the fast run's drag counts against the proposed controller's target; the baseline's does not
    assert "| no drag | 1 | **missed** |" in text
    assert "2 runs of the proposed controller" in text
    assert f"Code: `{template['code']}`." in text
    # a sweep resumed after the code changed says so
    rows[0] = {**rows[0], "code": "0123456789-dirty"}
    assert "**The runs come from different code**" in report_markdown(read_meta(tmp_path), rows)


def test_the_report_counts_load_check_outcomes_by_whether_the_load_leaned(tmp_path):
    from palletrack.sweep.report import report_markdown
    from palletrack.sweep.store import read_meta

    run_sweep(mini(), out=tmp_path, n=1, workers=1, run_fn=fake_run)
    template = read_rows(tmp_path)[0][0]
    load_halt = "tracking invalid for 6 consecutive frames (last: the load moved on the pallet (...); now only 12 points)"

    def row(index, lean, outcome, halt=None, judged=40, shift=0.1, tilt=0.1, err=0.05, surfaces=0, wait=0.0):
        rec = {**(template["record"] or {}), "halt_reason": halt, "load_check_judged": judged, "max_load_shift_deg": shift,
               "invalid_estimates": 6 if halt else 0, "final_true_relative_tilt_deg": tilt, "max_tilt_error_deg": err,
               "pallet_surface_estimates": surfaces, "load_check_wait_s": wait}
        return {**template, "index": index, "outcome": outcome, "fault": "none", "feasible": True, "record": rec,
                "values": {**template["values"], "sim.load.carton.lean_deg": lean}}

    waited_out = "the load check could not judge the estimates for 5.0 s (last: ...)"
    rows = [row(0, 0.0, "completed"), row(1, 0.0, "halted", load_halt, shift=0.3),
            row(2, 0.8, "completed", shift=0.8, err=0.08, surfaces=40, wait=1.5), row(3, 1.2, "completed", judged=0, shift=None, tilt=1.1, err=1.1),
            row(4, 0.5, "halted", "the pallet needs a fork tilt of -6.4 deg", surfaces=3),
            row(5, 0.8, "halted", waited_out, err=0.3, wait=5.1, surfaces=2),
            row(6, 0.0, "halted", "tracking could not start: cannot start tracking: the load check is required "
                                  "(tracker.load_check_required) and cannot be built: ...", judged=0, shift=None, err=None)]
    text = report_markdown(read_meta(tmp_path), rows)
    # lean 0: 3 runs, 1 completed (parallel), 1 halted by the load check; leaning: 4 runs, 2
    # completed, 1 of them parallel (on the pallet's surfaces), one never judged and 1.1 deg off,
    # one halted after waiting 5.1 s for the check (two waited: median 3.3 s), two over 0.25 deg
    lines = {ln.split(" | ")[0]: ln for ln in text.splitlines() if ln.startswith(("| rides its pallet", "| leans |"))}
    # (a start the required check refused is a halt for another reason, never judged)
    assert lines["| rides its pallet (lean 0)"] == "| rides its pallet (lean 0) | 3 | 1 | 1 | 0 | 1 | 1 | 0 | 1 | 0 | — | 0.05° | 0.05° | 0 | 0.20° | 0.30° |"
    assert lines["| leans"] == "| leans | 4 | 2 | 1 | 3 | 1 | 1 | 0 | 1 | 2 | 3.30 s | 0.19° | 1.10° | 2 | 0.10° | 0.80° |"
    assert "### Load riding its pallet, halted by the load check (1)\n\n- run 1 " in text
    assert "### A valid estimate more than 0.25° off (2)\n\n- run 3 " in text and "- run 5 " in text
    assert "### Leaning load, not unloaded with the fork parallel to the pallet (3)" in text and "- run 3 " in text and "- run 4 " in text
    # a sweep without leaning loads or a load check has no such section
    plain_rows = [{**r, "values": template["values"], "record": template["record"]} for r in rows[:1]]
    assert "## Loads that lean" not in report_markdown(read_meta(tmp_path), plain_rows)


def test_a_run_reports_the_code_its_worker_imported(cfg):
    from palletrack.sweep.execute import execute
    from palletrack.sweep.provenance import code_version

    out = execute(fake_run, draw_run(parse_spec(MINI), cfg, 0).task)
    assert out["code"] == code_version() and out["outcome"] != "error"
