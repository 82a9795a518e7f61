"""Committed results carry no machine's absolute paths (reports, summaries, resume records)."""
import re

from tests.conftest import ROOT

ABSOLUTE = re.compile(r"(?<![\w.])/(?:work|home|root|tmp|mnt|Users|var/folders)/")


def test_no_absolute_paths_in_committed_results():
    offenders = []
    for path in (ROOT / "results").rglob("*"):
        if path.is_file() and path.suffix in (".md", ".json", ".csv", ".txt", ".log"):
            for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
                if ABSOLUTE.search(line):
                    offenders.append(f"{path.relative_to(ROOT)}:{n}")
    assert not offenders, offenders[:10]


def test_the_pattern_catches_an_absolute_path():
    assert ABSOLUTE.search("--report-dir /work/main/results/table/PID/trial0")
    assert not ABSOLUTE.search("--report-dir results/table/PID/trial0 and https://x.org/work/")
