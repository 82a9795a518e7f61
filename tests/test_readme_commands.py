"""The README's commands that need no hardware, at quick size, as a new user runs them, and the bad inputs
a new user gives them: every command ends with its work done and says so, or with one line naming the
problem and a non-zero status; never a traceback, a silent success or a dead end."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import pytest

from tests.conftest import ROOT

PY = sys.executable


def run(cmd: list[str], timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def ok(res: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert "Traceback" not in res.stdout + res.stderr
    assert res.stdout.strip() or res.stderr.strip(), "a silent success"
    return res


def one_line_failure(res: subprocess.CompletedProcess, says: str) -> None:
    assert res.returncode != 0, res.stdout + res.stderr
    text = res.stdout + res.stderr
    assert "Traceback" not in text, text[-2000:]
    # pybullet's build-time banner, and the documented warning of a model file with no checksum beside it
    lines = [line for line in res.stderr.strip().splitlines()
             if "pybullet build time" not in line and "loading without a checksum" not in line]
    assert len(lines) == 1 and says in lines[0], res.stderr


@pytest.fixture(scope="module")
def main_job(tmp_path_factory):
    """The main job at quick size, as deploy/start-sim.sh runs it (authenticated bus, lockstep)."""
    if not os.environ.get("AQUATRACK_ISOLATED"):
        pytest.fail("run inside deploy/isolated-bus.sh (the README's test command does)")
    out = tmp_path_factory.mktemp("main") / "run"
    res = ok(run([str(ROOT / "deploy" / "start-sim.sh"), "--frames", "80", "--quiet", "--report-dir", str(out)]))
    assert "frames 80" in res.stdout and "frames/s" in res.stdout
    return out


def test_the_main_job_reports_what_it_ran(main_job):
    summary = json.loads((main_job / "summary.json").read_text())
    assert summary["metrics"]["frames"] == 80 and summary["bus_auth"] is True
    assert summary["services"]["sim"]["hydro"] == summary["config"]["hydro"]
    md = (main_job / "summary.md").read_text()
    assert "frames/s from the first frame" in md and "| scenario | random |" in md


def test_the_tools_on_the_main_jobs_log(main_job, tmp_path):
    log = str(main_job / "run.lcmlog")
    played = ok(run([PY, "-m", "services.tools.play", log, "--speed", "0", "--lcm-url", "memq://"]))
    assert "played" in played.stdout
    ok(run([PY, "-m", "services.tools.to_mcap", log]))
    assert (main_job / "run.mcap").stat().st_size > 1000
    table = ok(run([PY, "-m", "services.launcher.processes"])).stdout.splitlines()
    readme = (ROOT / "README.md").read_text()
    assert all(row in readme for row in table[2:])


def test_the_onnx_example_as_a_dry_run(main_job, tmp_path):
    onnx = tmp_path / "dqn_h20.onnx"
    pytest.importorskip("onnxruntime")
    ok(run([PY, "-m", "services.dqn.export", "--policy", "services/dqn/policies/dqn_h20.pt", "--out", str(onnx)]))
    res = ok(run([str(ROOT / "deploy" / "start-robot.sh"), "--mode", "shared", "--policy", str(onnx), "--dry-run",
                  str(main_job / "run.lcmlog"), "--replay-speed", "0", "--quiet", "--no-record", "--report-dir",
                  str(tmp_path / "dry")]))
    assert "played 80 of 80 frames" in res.stdout
    summary = json.loads((tmp_path / "dry" / "summary.json").read_text())
    assert summary["metrics"]["mux_share"].get("dqn", 0) > 0  # the ONNX policy drove


def test_the_simulator_and_research_tools_at_quick_size(tmp_path):
    res = ok(run([PY, "-m", "sim.step_response", "--hydro", "coupled", "--speed-m-s", "0.6", "--yaw-rate-rad-s",
                  "0.4", "--step-at-s", "1", "--duration-s", "3", "--out", str(tmp_path / "step")]))
    assert any((tmp_path / "step").glob("*.csv")), res.stdout
    res = ok(run([PY, "-m", "research.detector.evaluate", "--frames", "20", "--seed", "777"]))
    assert "recall" in json.loads(res.stdout.strip().splitlines()[-1])


SERVICES = ["services.launcher", "services.pid", "services.mux", "services.dqn", "services.detector", "services.sim",
            "services.spiral", "services.camera"]


def documented_modules() -> list[str]:
    """Every module a tracked Markdown file runs as ``python -m MODULE``."""
    files = subprocess.run(["git", "ls-files", "*.md"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    text = " ".join((ROOT / f).read_text(errors="replace") for f in files.split())
    return sorted(set(re.findall(r"python -m ([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*)\b(?!\.<)", text)))  # not services.<name>


NAMED_COMMANDS = sorted(set(SERVICES) | set(documented_modules()))
"""The services and every command the documentation names."""


@pytest.fixture(scope="module")
def help_of():
    """Module -> its ``--help`` run, every NAMED_COMMANDS module's once, two at a time (one per core)."""
    with ThreadPoolExecutor(2) as pool:
        return dict(zip(NAMED_COMMANDS, pool.map(lambda m: run([PY, "-m", m, "--help"], timeout=120), NAMED_COMMANDS)))


@pytest.mark.parametrize("module", NAMED_COMMANDS)
def test_every_named_command_has_help(help_of, module):
    res = ok(help_of[module])
    assert "usage:" in res.stdout


@pytest.fixture(scope="module")
def bad_flag_of():
    """Module -> its run with a flag it does not have, every NAMED_COMMANDS module's once, two at a time."""
    with ThreadPoolExecutor(2) as pool:
        return dict(zip(NAMED_COMMANDS, pool.map(lambda m: run([PY, "-m", m, "--no-such-flag"], timeout=120),
                                                 NAMED_COMMANDS)))


@pytest.mark.parametrize("module", NAMED_COMMANDS)
def test_every_named_command_refuses_an_unknown_flag_in_one_line(bad_flag_of, module):
    """One line, status 2: naming the flag, or first the arguments it requires (argparse checks those first)."""
    res = bad_flag_of[module]
    assert res.returncode == 2, res.stdout[-1000:] + res.stderr[-1000:]
    one_line_failure(res, "")
    assert "--no-such-flag" in res.stderr or "arguments are required" in res.stderr, res.stderr


def corrupt_file(tmp_path, name: str) -> str:
    path = tmp_path / name
    path.write_bytes(os.urandom(4096))
    return str(path)


@pytest.mark.parametrize("case", ["missing", "folder", "garbage"])
def test_bad_files_are_one_line(tmp_path, case):
    def given(name: str) -> str:
        return {"missing": str(tmp_path / f"missing_{name}"), "folder": str(tmp_path),
                "garbage": corrupt_file(tmp_path, name)}[case]

    expect = {"missing": "no such file", "folder": "folder", "garbage": ""}[case]
    for cmd in ([PY, "-m", "services.tools.play", given("a.lcmlog"), "--lcm-url", "memq://"],
                [PY, "-m", "services.tools.to_mcap", given("b.lcmlog")],
                [PY, "-m", "services.tools.record_video", given("c.lcmlog"), "--out", str(tmp_path / "v.mp4")],
                [str(ROOT / "deploy" / "start-robot.sh"), "--dry-run", given("d.lcmlog"), "--no-record",
                 "--report-dir", str(tmp_path / "dry")]):
        one_line_failure(run(cmd, timeout=120), expect)
    for cmd in ([PY, "-m", "services.dqn.export", "--policy", given("p.pt"), "--out", str(tmp_path / "x.onnx")],
                [PY, "-m", "research.detector.evaluate", "--frames", "5", "--weights", given("w.pt")],
                [PY, "-m", "services.launcher", "--policy", given("q.pt"), "--quiet"]):
        one_line_failure(run(cmd, timeout=120), "")
