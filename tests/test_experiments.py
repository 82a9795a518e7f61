"""Each experiment's quick mode runs end to end (whole stacks, each trial on a bus of its own) and
writes its report with the paper's metrics."""
import json
import subprocess
import sys

from tests.conftest import ROOT


def test_all_experiments_quick(tmp_path):
    out = subprocess.run([sys.executable, "-m", "services.launcher.experiments", "all", "--quick", "--out", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout + out.stderr
    table = (tmp_path / "table" / "report.md").read_text()
    for column in ("DQN H=5", "DQN H=10", "DQN H=20", "DQN H=30", "PID"):
        assert column in table
    for metric in ("Yaw cumulative reward", "Pitch cumulative reward", "Tracking length", "Yaw immediate reward average"):
        assert metric in table
    results = json.loads((tmp_path / "table" / "table.json").read_text())
    assert results["PID"]["tracking_length"][0] > 0
    study2 = (tmp_path / "study2" / "report.md").read_text()
    assert "right_rear_flipper_failed" in study2 and (tmp_path / "study2" / "study2.png").stat().st_size > 5000
    # study 2's DQN carries its weights from trial to trial
    assert (tmp_path / "study2" / "right_rear_flipper_failed" / "dqn" / "trial0" / "policy.pt").is_file()
    assert "with confidence" in (tmp_path / "study3" / "report.md").read_text()
    # every trial was a whole supervised stack that ran its frames or stopped when the target was lost
    summary = json.loads((tmp_path / "table" / "PID" / "trial0" / "summary.json").read_text())
    assert summary["metrics"]["frames"] >= 1 and set(summary["restarts"]) >= {"sim", "detector", "pid", "mux"}


def test_trial_stops_when_the_target_is_lost_beyond_recovery(udpm_url, tmp_path):
    out = subprocess.run([sys.executable, "-m", "services.launcher", "--lcm-url", udpm_url, "--mode", "rl_only",
                          "--policy", "none", "--training", "false", "--frames", "3000", "--on-lost", "stop",
                          "--lost-limit-frames", "25", "--no-record", "--quiet", "--report-dir", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    m = json.loads((tmp_path / "summary.json").read_text())["metrics"]
    assert m["lost_beyond_recovery"]  # fresh weights alone lose the diver
    assert m["frames"] == m["tracking_length"] + 26  # the trial ended right there
