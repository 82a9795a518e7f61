"""Offline pre-training from a recorded log."""
import json
import subprocess
import sys

from tests.conftest import ROOT
from tests.replay.harness import LOGS


def test_pretrain_from_a_recorded_log(tmp_path):
    out = subprocess.run([sys.executable, "-m", "research.dqn.pretrain", str(LOGS / "sim_oracle.lcmlog"), "--out",
                          str(tmp_path / "pre.pt"), "--steps", "50", "--history", "5"], cwd=ROOT, capture_output=True,
                         text=True, timeout=300, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert 100 <= r["transitions"] <= 150  # one per logged frame after the first, while the target was seen
    from services.dqn.agent import DoubleDqnAgent
    payload = DoubleDqnAgent.read_checkpoint(tmp_path / "pre.pt")
    assert payload["meta"]["history"] == 5 and payload["updates"] == 50
