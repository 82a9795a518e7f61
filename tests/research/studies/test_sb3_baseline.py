"""The SB3 baseline quick mode trains DQN and PPO and reports them beside the project policy."""
import json
import subprocess
import sys

from tests.conftest import ROOT


def test_sb3_baseline_quick_trains_both_and_reports_them_beside_the_project_policy(tmp_path):
    import pytest

    pytest.importorskip("stable_baselines3")
    out = subprocess.run([sys.executable, "-m", "research.studies.sb3_baseline", "--out", str(tmp_path), "--quick"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads((tmp_path / "sb3.json").read_text())
    assert set(report["columns"]) == {"project DQN H=20 (shipped)", "SB3 DQN", "SB3 PPO"}
    assert all(c["tracking_length"]["n"] == 2 for c in report["columns"].values())
    assert report["training"]["dqn"]["timesteps"] == 600 and (tmp_path / "ppo.zip").is_file()
