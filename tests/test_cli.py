import subprocess
import sys

from palletrack.cli import main


def test_kinematics_self_check_reports_table(capsys):
    assert main(["kinematics"]) == 0
    out = capsys.readouterr().out
    assert "dz_cam/dh" in out and out.strip().endswith("OK")


def test_kinematics_flags_a_camera_that_cannot_see_the_pallet(capsys):
    # pointing the camera straight forward: the pallet below it is out of view
    assert main(["kinematics", "--set", "truck.camera_mount.pitch_down_deg=0"]) == 1
    assert "not in view" in capsys.readouterr().out


def test_bad_config_exits_2_with_key_path():
    proc = subprocess.run(
        [sys.executable, "-m", "palletrack.cli", "config", "--set", "truck.tilt_range_deg=[3,1]"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "truck.tilt_range_deg: lower bound must be < upper bound" in proc.stderr
    assert "Traceback" not in proc.stderr
