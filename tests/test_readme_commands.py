"""The README's commands that need no hardware, at quick size, as a new user runs them, and the bad inputs
a new user gives them: every command ends with its work done and says so, or with one line naming the
problem and a non-zero status; never a traceback, a silent success or a dead end."""
from __future__ import annotations

import json
import os
import re
import shlex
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
    assert (tmp_path / "step" / "trajectory.csv.gz").is_file(), res.stdout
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


HELP_AND_BAD_FLAG = """
import contextlib, io, json, runpy, sys
module, results = sys.argv[1], []
for flag in ("--help", "--no-such-flag"):
    sys.argv, out, err, code = [module, flag], io.StringIO(), io.StringIO(), 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            runpy.run_module(module, run_name="__main__", alter_sys=True)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    results.append([code, out.getvalue(), err.getvalue()])
print(json.dumps(results))
"""
"""Runs ``python -m MODULE --help`` and ``python -m MODULE --no-such-flag`` one after the other in one process
(runpy, as ``python -m`` does; the module's imports paid once) and prints each one's status, stdout and stderr."""


@pytest.fixture(scope="module")
def flag_runs():
    """Module -> (its ``--help`` run, its run with a flag it does not have), every NAMED_COMMANDS module's in one
    process, two modules at a time (one per core)."""
    def both(module):
        res = run([PY, "-c", HELP_AND_BAD_FLAG, module], timeout=180)
        assert res.returncode == 0, res.stderr[-2000:]
        return tuple(subprocess.CompletedProcess([module, flag], code, out, err)
                     for flag, (code, out, err) in zip(("--help", "--no-such-flag"), json.loads(res.stdout.splitlines()[-1])))

    with ThreadPoolExecutor(2) as pool:
        return dict(zip(NAMED_COMMANDS, pool.map(both, NAMED_COMMANDS)))


@pytest.fixture(scope="module")
def help_of(flag_runs):
    return {module: runs[0] for module, runs in flag_runs.items()}


@pytest.mark.parametrize("module", NAMED_COMMANDS)
def test_every_named_command_has_help(help_of, module):
    res = ok(help_of[module])
    assert "usage:" in res.stdout


@pytest.fixture(scope="module")
def bad_flag_of(flag_runs):
    return {module: runs[1] for module, runs in flag_runs.items()}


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


def test_flags_are_taken_only_whole():
    """argparse's prefix matching would take `--frame 100` as `--frames 100` on a robot's command line."""
    res = run([PY, "-m", "services.launcher", "--frame", "100", "--quiet"], timeout=120)
    assert res.returncode == 2, res.stdout + res.stderr
    one_line_failure(res, "--frame")
    from services.runtime.cli import OneLineParser
    parser = OneLineParser()
    parser.add_argument("--frames", type=int)
    with pytest.raises(SystemExit):
        parser.parse_args(["--frame", "100"])
    assert parser.parse_args(["--frames", "100"]).frames == 100


def test_every_command_line_parser_is_a_one_line_parser():
    """A plain argparse.ArgumentParser would take abbreviations and dump its usage on a bad flag."""
    files = subprocess.run(["git", "ls-files", "services", "research", "sim", "tests/benchmarks", "deploy"],
                           cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    plain = [f for f in files if f.endswith(".py") and "argparse.ArgumentParser(" in (ROOT / f).read_text()]
    assert plain == []


def test_a_benchmark_without_its_data_says_so_in_one_line(tmp_path):
    res = run([PY, "-m", "tests.benchmarks.bench_tracker", "--mot-dir", str(tmp_path)], timeout=120)
    assert res.returncode == 2
    one_line_failure(res, "no MOT15 detection files")


def test_experiments_help_lists_every_experiment(help_of):
    from research.studies.experiments import EXPERIMENTS, ROUTED
    usage = help_of["research.studies.experiments"].stdout
    assert all(name in usage for name in (*EXPERIMENTS, *ROUTED))


PARSE_ONLY = """
import argparse, runpy, sys
parse = argparse.ArgumentParser.parse_args
def parse_only(self, args=None, namespace=None):
    parse(self, args, namespace)
    print("parsed")
    raise SystemExit(0)
argparse.ArgumentParser.parse_args = parse_only
sys.argv = [sys.argv[1]] + sys.argv[2:]
runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
"""
"""Runs ``python -m MODULE ARGS`` up to its first parse_args and stops there: the README's own flags and
values, checked by the module's own parser without running the (hours-long) work they ask for."""


def readme_commands() -> list[str]:
    """Every command the README shows: its code blocks' lines and its inline code that starts like one."""
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", text, re.S)
    lines = [line.split("#")[0].strip().rstrip("&").strip() for b in blocks for line in b.splitlines()]
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    spans = [" ".join(s.split()) for s in re.findall(r"`([^`]+)`", prose)]
    starts = r"(CLASSPATH=\S+ )?(python -m|\.venv/bin/|deploy/|lcm-|tensorboard)"
    return sorted({c for c in lines + spans if c and re.match(starts, c)})


LAUNCHER_WRAPPERS = {"deploy/start-sim.sh": ["--target", "sim", "--bus-auth"], "deploy/start-robot.sh": ["--target", "robot"]}
"""The launcher's flags each wrapper adds before the user's (the scripts themselves)."""


def how_checked(cmd: str) -> tuple[str, list[str]]:
    """("parse", [module, args...]) for a command whose flags the module's parser checks here, ("exists",
    [path]) for a program or script named with no work to check, or ("mention", []) for a placeholder."""
    words = shlex.split(re.sub(r"^CLASSPATH=\S+ ", "", cmd).replace("<run>", "RUN"))
    if "..." in cmd or "CMD..." in cmd or words[-1].endswith("NAME"):
        return "mention", []
    if words[0] == "deploy/isolated-bus.sh" and words[1:2] == [".venv/bin/python"]:
        words = words[1:]
    if words[0] in (".venv/bin/python", "python") and words[1] == "-m":
        return "parse", words[2:]
    if words[0] in LAUNCHER_WRAPPERS:
        rest = [w for i, w in enumerate(words[1:]) if w != "--dry-run" and (i == 0 or words[i] != "--dry-run")]
        return "parse", ["services.launcher", *LAUNCHER_WRAPPERS[words[0]], *rest]
    if words[0].startswith("lcm-") and len(words) == 1:  # a tool named in prose: the venv's
        return "exists", [f".venv/bin/{words[0]}"]
    return "exists", [words[0]]


def test_every_readme_command_is_checked():
    """Each command the README shows either parses as written with its module's own parser (its flags and
    values exist and are valid), or, a program named without work, exists and is executable; the commands
    a new user runs first are run for real above (the main job, the tools on its log, the dry runs)."""
    cmds = readme_commands()
    assert "deploy/start-sim.sh" in cmds and any(c.startswith("python -m research.studies.experiments") for c in cmds)
    bare = [c for c in cmds if re.match(r"(lcm-\S+|tensorboard) \S", c)]
    assert bare == [], f"a tool with arguments needs its venv path (.venv/bin/...) in the README: {bare}"
    parses = []
    for cmd in cmds:
        kind, what = how_checked(cmd)
        if kind == "exists":
            assert os.access(ROOT / what[0], os.X_OK), f"{cmd}: {what[0]} is not an executable in the checkout"
        elif kind == "parse":
            parses.append((cmd, what))
    assert len(parses) >= 20
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda p: run([PY, "-c", PARSE_ONLY, *p[1]], timeout=120), parses))
    bad = [(cmd, res.stderr.strip().splitlines()[-1:]) for (cmd, _), res in zip(parses, results)
           if res.returncode != 0 or not ("parsed" in res.stdout or "usage:" in res.stdout)]
    assert bad == []
