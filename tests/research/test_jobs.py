"""The Ray backend: the same per-trial results as the local one with a killed worker retried, the sweep,
and a clear message without Ray. Each test starts a local Ray of 2 CPUs (through the command)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT

pytest.importorskip("ray")

METRICS = ("frames", "tracking_length", "cumulative_reward_yaw", "cumulative_reward_pitch", "mux_share")


def experiments(out: Path, *extra: str, wait: bool = True):
    # the bus trials (the table's batched default runs in this process, not as jobs)
    cmd = [sys.executable, "-m", "research.studies.experiments", "table", "--quick", "--engine", "bus", "--workers", "2",
           "--out", str(out), *extra]
    if not wait:
        return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    return run


def trial_metrics(out: Path) -> dict:
    return {str(p.parent.relative_to(out)): {k: json.loads(p.read_text())["metrics"][k] for k in METRICS}
            for p in sorted((out / "table").rglob("summary.json"))}


def test_quick_table_on_ray_gives_the_local_backends_trials_with_a_killed_worker_retried(tmp_path):
    # the table on Ray, one worker SIGKILLed mid-trial
    out = tmp_path / "ray"
    proc = experiments(out, "--backend", "ray", wait=False)
    killed = None
    deadline = time.monotonic() + 300
    while killed is None and proc.poll() is None and time.monotonic() < deadline:
        for record in (out / "table").rglob("worker.json") if (out / "table").is_dir() else []:
            log = record.parent / "launcher.log"
            if not (record.parent / "summary.json").is_file() and log.is_file() and "run:" in log.read_text():
                killed = json.loads(record.read_text())["pid"]  # the Ray worker running this trial
                os.kill(killed, signal.SIGKILL)
                killed = (killed, record.parent)
                break
        time.sleep(0.2)
    out_text = proc.communicate(timeout=600)[0]
    assert killed is not None, "no trial was seen running"
    assert proc.returncode == 0, out_text[-3000:]
    summary = json.loads((killed[1] / "summary.json").read_text())
    assert summary["stopped_early"] is None and summary["metrics"]["frames"] == 300  # the retry ran it whole
    assert json.loads((killed[1] / "worker.json").read_text())["pid"] != killed[0]
    on_ray = json.loads((out / "table" / "table.json").read_text())
    assert all(column["tracking_length"]["n"] == 1 for column in on_ray.values())  # once each
    # the table's bus trials: the DQN columns evaluate fixed weights (no learning, no exploration), the paper's
    # gains reach the PID, and every trial was a whole supervised stack
    table = out / "table"
    assert "--training false" in json.loads((table / "DQN_H20" / "trial0" / "summary.json").read_text())["command"]
    paper = json.loads((table / "PID_paper_gains" / "trial0" / "summary.json").read_text())
    assert "--extra=pid:--pitch-kp=0.065" in paper["command"]
    summary = json.loads((table / "PID_tuned" / "trial0" / "summary.json").read_text())
    assert summary["metrics"]["frames"] >= 1 and set(summary["restarts"]) >= {"sim", "detector", "pid", "mux"}
    # lockstep trials are deterministic under their seeds: the retried trial and one other, run again on the
    # local backend (the command reuses the other trials), are Ray's
    rerun = {killed[1], table / ("PID_tuned" if killed[1].parent.name != "PID_tuned" else "DQN_H20") / "trial0"}
    on_ray = trial_metrics(out)
    for folder in rerun:
        (folder / "summary.json").unlink()
    local = experiments(out, "--backend", "local")
    assert "trials run now: 2," in (table / "report.md").read_text(), local.stdout[-2000:]
    assert len(on_ray) == 6 and trial_metrics(out) == on_ray


def test_sweep_runs_two_tiny_trials_side_by_side_and_writes_its_report(tmp_path):
    run = subprocess.run([sys.executable, "-m", "research.dqn.sweep", "--out", str(tmp_path), "--samples", "2",
                          "--workers", "2", "--envs", "2", "--stage1-frames", "200", "--pretrain-steps", "20",
                          "--stage2-frames", "300", "--stage3-frames", "300", "--validation-trials", "1",
                          "--validation-frames", "100"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    rows = (tmp_path / "trials.csv").read_text().strip().splitlines()
    assert len(rows) == 3 and "learning_rate" in rows[0]
    report = (tmp_path / "report.md").read_text()
    assert "Best settings:" in report and (tmp_path / "sweep.png").stat().st_size > 5000
    assert len(list((tmp_path / "trials").glob("*/stage2.pt"))) == 2


def test_ray_backend_without_ray_is_one_clear_line():
    script = ("import sys; sys.modules['ray'] = None\n"
              "from research.studies.experiments import main\n"
              "sys.exit(main(['table', '--quick', '--backend', 'ray', '--out', '/tmp/unused']))\n")
    run = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and run.stderr.strip().count("\n") == 0
    assert "pip install -e '.[cluster]'" in run.stderr
