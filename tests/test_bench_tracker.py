"""The benchmark runs end to end and ends with its JSON line (speed itself is not tested)."""

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench" / "tracker.py"


def test_bench_prints_figures_and_a_json_last_line():
    proc = subprocess.run(
        [sys.executable, str(BENCH), "--frames", "3", "--passes", "1"], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    summary = json.loads(lines[-1])
    for key in ("update_median_ms", "update_p95_ms", "threads", "open3d_ratio", "naive_ratio", "update_median_ms_1thread",
                "no_checks_median_ms", "checks_ratio"):
        assert key in summary
    assert summary["threads"] == 2 and summary["update_median_ms"] > 0 and summary["naive_ratio"] > 0
    assert summary["invalid_frames"] == 0 and summary["max_tilt_err_deg"] < 0.05
    try:
        import open3d  # noqa: F401
    except Exception:
        assert summary["open3d_ratio"] is None and "open3d not available" in proc.stdout
    else:
        assert summary["open3d_ratio"] > 0


def test_bench_says_so_when_open3d_is_missing():
    proc = subprocess.run(
        [sys.executable, str(BENCH), "--frames", "2", "--passes", "1", "--no-open3d"], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    assert "open3d not available" in proc.stdout
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["open3d_ratio"] is None and summary["open3d_median_ms"] is None
