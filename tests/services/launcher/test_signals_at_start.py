"""A signal at any moment of the main job's start: while Python imports, while the launcher checks, while the
services start, once frames run. Each ends with one last line saying so, status 128 + the signal's number,
no traceback, nothing of the run left running, and a report wherever the run had begun (a report folder
with summary.json marked stopped early); before that, no folder at all. SIGINT goes to the process group, as
a terminal's Ctrl-C does; SIGTERM to the process alone, as a supervisor's stop does."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from tests.conftest import ROOT

MOMENTS = [("SIGINT", 0.2), ("SIGINT", 0.8), ("SIGINT", 1.6), ("SIGTERM", 1.2), ("SIGINT", 2.6), ("SIGINT", 4.0),
           ("SIGTERM", 5.0), ("SIGINT", 7.0)]
"""(signal, seconds after the start): from the shell scripts and Python's imports (about 2 s here) through the
checks and the services' start (2-5 s) to running frames."""


def session_processes(sid: int) -> list[str]:
    """The processes still in session ``sid`` (pid and command line)."""
    out = subprocess.run(["ps", "-e", "-o", "sid=,pid=,args="], capture_output=True, text=True).stdout
    return [line.strip() for line in out.splitlines() if line.split() and line.split()[0] == str(sid)]


def start_and_signal(name: str, after_s: float, report: os.PathLike) -> dict:
    proc = subprocess.Popen([str(ROOT / "deploy" / "start-sim.sh"), "--frames", "0", "--quiet", "--report-dir",
                             str(report)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # its own session: the "terminal" the test signals
    time.sleep(after_s)
    sig = getattr(signal, name)
    if name == "SIGINT":
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:  # the signal was lost: end the stack, so that it cannot disturb later tests
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        err += f"\n(not stopped by {name} at {after_s} s within 60 s: killed)"
    deadline = time.monotonic() + 5.0  # children get SIGTERM from the launcher or when it dies: a moment to end
    while session_processes(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    return {"code": proc.returncode, "out": out, "err": err, "left": session_processes(proc.pid)}


@pytest.fixture(scope="module")
def stopped(tmp_path_factory):
    if not os.environ.get("AQUATRACK_ISOLATED"):
        pytest.fail("run inside deploy/isolated-bus.sh (the README's test command does)")
    base = tmp_path_factory.mktemp("signals")
    keys = set(Path(tempfile.gettempdir()).glob("aquatrack-bus-key-*"))
    with ThreadPoolExecutor(2) as pool:  # two at a time: the moments spread over the start either way
        runs = list(pool.map(lambda m: start_and_signal(m[0], m[1], base / f"{m[0]}-{m[1]}"), MOMENTS))
    return base, runs, set(Path(tempfile.gettempdir()).glob("aquatrack-bus-key-*")) - keys


@pytest.mark.parametrize("index", range(len(MOMENTS)), ids=[f"{n}-at-{t}s" for n, t in MOMENTS])
def test_a_signal_at_any_moment_of_the_start(stopped, index):
    base, runs, _ = stopped
    name, after_s = MOMENTS[index]
    run, report = runs[index], base / f"{name}-{after_s}"
    text = run["out"] + run["err"]
    assert run["code"] == 128 + getattr(signal, name), text[-3000:]
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text[-3000:]
    assert run["left"] == [], run["left"]
    last = run["err"].strip().splitlines()[-1]
    if report.exists():  # the run had begun: it ends with its report, marked stopped early
        assert last.startswith(f"launcher: stopped early by {name}"), last
        summary = json.loads((report / "summary.json").read_text())
        assert summary["stopped_early"] == f"by {name}"
        assert "stopped early" in (report / "summary.md").read_text()
        assert f"stopped early (by {name})" in run["out"]
    else:  # stopped while the script set up, Python imported or the launcher checked: nothing had started
        assert last in {f"{prog}: stopped by {name} while starting; nothing had started"
                        for prog in ("start-sim", "launcher")}, last


def test_the_moments_cover_both_endings(stopped):
    """The test is only worth its time if some moments fall before the run begins and some after."""
    base, _, _ = stopped
    begun = [(base / f"{n}-{t}").exists() for n, t in MOMENTS]
    assert any(begun) and not all(begun), begun


def test_no_run_leaves_its_bus_key_behind(stopped):
    assert stopped[2] == set()
