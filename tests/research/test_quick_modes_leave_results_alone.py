"""The quick modes of README.md's and results/README.md's research commands, run as written (no --out),
leave the committed results alone: their output lands under runs/ (git-ignored), `git status` of
results/ stays empty (ignored files included), and nobody made that true by ignoring files under
results/.

Everything runs in a temporary copy of the working tree (its tracked and untracked, not ignored files,
committed into a git repository of its own), so a tool that still wrote into results/ would change
the copy, never this checkout. The sizes are the ones tests/research/ already uses.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from tests.conftest import ROOT

ALLOWED_ROOT_IGNORES = {
    "/results/tmp/",
    "/results/policies/**/*.pt",
    "/results/policies/**/*.pt.sha256",
    "/results/**/worker.json",
    "/results/sb3/*.zip",
}
"""The .gitignore rules about results/ as they stood when this test was written (issue 26): checkpoints and
SB3 models of the recorded campaigns, worker records of trials, results/tmp/. A new rule here would hide a
tool's writes into results/ from git status: move the output to runs/ instead."""
ALLOWED_RESULTS_IGNORES = {"*.pt", "*.log", "*.lcmlog", "**/*trial[0-9]*/**/*.png",
                           "**/*trial[0-9]*/*.png", "render_eval/", "render_check/", "study3/*/policies/",
                           "benchmark2/**/episodes.csv", "study3/mechanism*/**/episodes.csv",
                           "benchmark2/*/seed*/block-*.zip", "benchmark2/*/seed*/*.onnx"}
"""results/.gitignore: trial folders keep only what the reports are built from (issue 26), and what the repository
stopped carrying (issue 43: checkpoints (their .pt.sha256 stay), per-trial images, render trees, the trainers'
per-episode logs of benchmark 2 and study 3's mechanism (the older tracked ones stay tracked), benchmark 2's PPO
models and exports, each named with its sha256 in results/UNTRACKED.sha256 where
one was once committed). The `git status --ignored` check
below still sees a quick mode's write under any of these."""
TINY_TRAINER = ["--envs", "2", "--batch-size", "32", "--train-every", "2", "--stage1-frames", "200",
                "--pretrain-steps", "20", "--stage2-frames", "400", "--stage3-frames", "400"]
"""tests/research/dqn/test_vector_train.py's tiny curriculum."""


def git(cwd: Path, *args: str) -> str:
    return subprocess.run(["git", "-c", "user.name=test", "-c", "user.email=test@localhost", *args], cwd=cwd,
                          check=True, capture_output=True, text=True).stdout


def copy_of_the_working_tree(dest: Path) -> Path:
    listed = git(ROOT, "ls-files", "-z", "--cached", "--others", "--exclude-standard").split("\0")
    for name in filter(None, listed):
        src = ROOT / name
        if src.is_file() or src.is_symlink():  # a tracked file deleted in this checkout is not copied
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name, follow_symlinks=False)
    git(dest, "init", "-q")
    git(dest, "add", "-A")
    git(dest, "commit", "-q", "-m", "the working tree")
    return dest


def ignore_rules(path: Path) -> set[str]:
    if not path.is_file():
        return set()
    return {line.strip() for line in path.read_text().splitlines() if line.strip() and not line.startswith("#")}


def results_rules(repo: Path) -> set[str]:
    return {r for r in ignore_rules(repo / ".gitignore") if r.startswith(("/results", "results/", "results"))}


def run(copy: Path, *args: str, timeout: int = 300) -> str:
    # cwd = the copy: `python -m` imports the copy's research/ and services/ (the tools' ROOT is the copy)
    out = subprocess.run([sys.executable, "-m", *args], cwd=copy, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, " ".join(args) + "\n" + out.stdout[-3000:] + out.stderr[-3000:]
    return out.stdout


def test_quick_modes_write_under_runs_and_leave_results_alone(tmp_path):
    copy = copy_of_the_working_tree(tmp_path / "tree")
    assert git(copy, "status", "--porcelain", "--ignored", "--", "results") == ""

    # experiments: the table's quick mode (every experiment takes its output folder from the same default;
    # all of them at quick size run in tests/research/studies/test_experiments.py), then the table again:
    # every trial reused, and the report says so
    run(copy, "research.studies.experiments", "table", "--quick", timeout=600)
    quick = copy / "runs" / "experiments-quick"
    assert (quick / "table" / "report.md").is_file()
    first = (quick / "table" / "report.md").read_text()
    assert "trials run now: 6," in first and "none reused from earlier runs" in first
    run(copy, "research.studies.experiments", "table", "--quick")
    again = (quick / "table" / "report.md").read_text()
    assert "trials run now: 0, their own run time 0 s" in again
    assert "reused from earlier runs of the same command: 6" in again and "not spent now" in again

    # the PID gain search and the policy campaign at CI size (sb3_baseline --quick: its default is checked
    # below; its run is tests/research/studies/test_sb3_baseline.py's), side by side (one core each)
    searches = [
        [sys.executable, "-m", "research.studies.pid_search", "--quick", "--workers", "1"],
        [sys.executable, "-m", "research.dqn.train_policies", "--histories", "5", "--seeds", "0", "--workers", "1",
         "--validation-trials", "1", "--validation-frames", "100", *TINY_TRAINER],
    ]
    procs = [subprocess.Popen(cmd, cwd=copy, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for cmd in searches]
    for cmd, proc in zip(searches, procs):
        out = proc.communicate(timeout=300)[0]
        assert proc.returncode == 0, " ".join(cmd[2:]) + "\n" + out[-3000:]
    assert json.loads((copy / "runs" / "pid_search-quick" / "best.json").read_text())
    assert (copy / "runs" / "policies" / "report.md").is_file()
    assert (copy / "runs" / "policies" / "h5" / "seed0" / "stage3.pt").is_file()

    # nothing committed changed, results/ has no new file (not even an ignored one), and no new ignore rule
    assert git(copy, "status", "--porcelain", "--ignored", "--", "results") == ""
    assert git(copy, "status", "--porcelain") == ""  # nor any other tracked file (policies, sim/ tables)
    for repo in (copy, ROOT):
        assert results_rules(repo) <= ALLOWED_ROOT_IGNORES, results_rules(repo) - ALLOWED_ROOT_IGNORES
        hiding = {r for r in ignore_rules(repo / "results" / ".gitignore") if not r.startswith("!")}  # "!" re-includes
        assert hiding <= ALLOWED_RESULTS_IGNORES, hiding - ALLOWED_RESULTS_IGNORES
        nested = [p for p in (repo / "results").rglob(".gitignore") if p != repo / "results" / ".gitignore"]
        assert nested == [], nested


TOOLS_WITH_OUTPUT = ["research.studies.experiments", "research.studies.pid_search",
                       "research.studies.sb3_baseline", "research.dqn.train_policies",
                       "research.detector.calibrate", "research.detector.train_cnn",
                       "research.studies.study2", "research.studies.pid_tune", "research.studies.study3",
                       "research.studies.benchmark", "research.studies.benchmark2"]
"""The research tools that have a default output folder."""


@pytest.fixture(scope="module")
def help_of():
    """Tool -> its ``--help`` run, every TOOLS_WITH_OUTPUT tool's once, two at a time (one per core)."""
    def help_run(module):
        return subprocess.run([sys.executable, "-m", module, "--help"], cwd=ROOT, capture_output=True, text=True,
                              timeout=120)
    with ThreadPoolExecutor(2) as pool:
        return dict(zip(TOOLS_WITH_OUTPUT, pool.map(help_run, TOOLS_WITH_OUTPUT)))


@pytest.mark.parametrize("module", TOOLS_WITH_OUTPUT)
def test_default_output_is_under_runs(help_of, module):
    """Every research tool that has a default output folder names one under runs/ in its --help."""
    out = help_of[module]
    assert out.returncode == 0, out.stderr
    text = " ".join(out.stdout.split())
    assert "runs/" in text and "default: results" not in text
