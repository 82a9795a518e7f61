"""Fail fast by cause: what the launcher can check cheaply is checked before any process starts (one
line, exit 2, no report folder), and a service's configuration error (exit 2) stops the start-up at
once, however long the service took to start, with that service's own one-line reason."""
import shutil
import subprocess
import sys
import time

import pytest

from services.dqn.config import shipped_policy
from services.launcher.processes import process
from services.launcher.supervisor import Child, StartupFailure, Supervisor
from tests.conftest import ROOT


def launch(*args, timeout=120):
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "services.launcher", "--quiet", "--no-record", *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=timeout)
    return res, time.monotonic() - t0


@pytest.mark.parametrize("args, says", [
    (["--frames", "-5"], "--frames -5: must be 0 (until stopped) or more"),
    (["--history", "0"], "--history 0: must be at least 1"),
    (["--replay-speed", "-1"], "--replay-speed -1.0: must be 0"),
    (["--policy", "services"], "is a folder, not a policy file"),
    (["--policy", "missing.pt"], "missing.pt: DQN policy not found"),
    (["--policy", "README.md"], "not a .pt checkpoint or an .onnx export"),
    (["--backend", "yolo"], "--extra detector:--yolo-model=PATH"),
    (["--backend", "yolo", "--extra", "detector:--yolo-model=missing.onnx"], "missing.onnx: no such file"),
    (["--extra", "nosuch:--x=1"], "unknown service 'nosuch'"),
    (["--extra", "mux:--mode=fast"], "mux: argument --mode: invalid choice: 'fast'"),
    (["--extra", "mux:--no-such-flag=1"], "mux: unrecognized arguments: --no-such-flag=1"),
    (["--extra", "sim:--hydro=bogus"], "sim: argument --hydro: invalid choice: 'bogus'"),
    (["--hydro", "bogus"], "argument --hydro: invalid choice: 'bogus'"),
    (["--buoyancy-coef", "abc"], "argument --buoyancy-coef: invalid float value: 'abc'"),
    (["--bus-key-file", "missing.key"], "missing.key"),
    (["--target", "sim", "--replay", "README.md"], "--replay is a dry run of the robot stack"),
])
def test_bad_arguments_are_one_line_before_anything_starts(tmp_path, args, says):
    report = tmp_path / "report"
    res, took_s = launch(*args, "--report-dir", str(report))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("launcher: ") and says in lines[0], res.stderr
    assert "Traceback" not in res.stdout + res.stderr
    assert not report.exists()  # nothing left behind
    assert took_s < 30.0


def test_a_report_folder_that_cannot_be_made_is_one_line(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    for folder, says in ((blocker, "exists and is not a folder"), (blocker / "below", "is not writable"),
                         (ROOT / "README.md" / "x", "is not writable")):
        res, _ = launch("--report-dir", str(folder))
        assert res.returncode == 2 and says in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_a_truncated_policy_is_refused_before_anything_starts(tmp_path):
    """No checksum beside it: the launcher reads the checkpoint itself, so nothing starts and nothing is
    left behind (the DQN's own load would refuse it too, with exit 2: the next test's path)."""
    policy = tmp_path / "truncated.pt"
    data = shipped_policy(20).read_bytes()
    policy.write_bytes(data[: len(data) // 2])
    res, took_s = launch("--policy", str(policy), "--frames", "50", "--report-dir", str(tmp_path / "run"))
    assert res.returncode == 2, res.stdout + res.stderr
    errors = [line for line in res.stderr.strip().splitlines() if "loading without a checksum" not in line]
    assert errors == [f"launcher: --policy {policy}: not a readable checkpoint ({errors[0].rsplit('(', 1)[1]}"]
    assert not (tmp_path / "run").exists() and took_s < 30.0


def test_a_configuration_error_is_never_restarted(tmp_path):
    """Supervisor on its own: exit 2 during start-up raises at once; once running, a child allowed to fail
    (the DQN on the robot) stays down, recorded, and the others run on."""
    failing = Child(process("pid"), ["--yaw-kp", "abc"])
    supervisor = Supervisor([failing], "memq://", tmp_path)
    supervisor.start(failing)
    failing.popen.wait(timeout=60)
    with pytest.raises(StartupFailure, match=r"pid: .*invalid float value: 'abc'.*exit 2: configuration"):
        supervisor.poll(finished=set())
    assert failing.restarts == 0

    late = Child(process("dqn"), ["--checkpoint", str(tmp_path / "missing.pt")])
    supervisor = Supervisor([late], "memq://", tmp_path)
    supervisor.running, supervisor.may_fail = True, {"dqn"}
    supervisor.start(late)
    late.popen.wait(timeout=60)
    for _ in range(3):
        supervisor.poll(finished=set())
        time.sleep(0.2)
    assert late.popen is None and late.restarts == 0
    assert "missing.pt" in supervisor.config_failures["dqn"]
    assert [e["event"] for e in supervisor.events] == ["start", "exit"]


def test_a_shipped_policy_copied_with_its_checksum_starts(tmp_path):
    """The policy check passes a good file: the copy (with its .sha256) runs a short stack to the end."""
    policy = tmp_path / "dqn_h20.pt"
    shutil.copy(shipped_policy(20), policy)
    shutil.copy(str(shipped_policy(20)) + ".sha256", str(policy) + ".sha256")
    res, _ = launch("--policy", str(policy), "--frames", "30", "--report-dir", str(tmp_path / "run"))
    assert res.returncode == 0, res.stdout + res.stderr


def test_truncated_cnn_weights_stop_the_start_up_with_the_detectors_reason(tmp_path):
    """The detector, not the simulator, is named: its own load refuses the file (no checksum beside it)."""
    from services.detector.cnn import DEFAULT_WEIGHTS

    weights = tmp_path / "cnn.pt"
    data = DEFAULT_WEIGHTS.read_bytes()
    weights.write_bytes(data[: len(data) // 3])
    res, took_s = launch("--backend", "cnn", "--extra", f"detector:--weights={weights}", "--frames", "20",
                         "--report-dir", str(tmp_path / "run"))
    assert res.returncode == 2, res.stdout + res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("launcher: detector: ") and str(weights) in last and "sim.log" not in last
    assert "Traceback" not in res.stderr and took_s < 60.0
