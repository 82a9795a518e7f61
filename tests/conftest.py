import itertools
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_ports = itertools.count(7700 + (os.getpid() % 50) * 20)


@pytest.fixture
def udpm_url():
    """A udpm URL of its own for one test, usable only inside the isolated bus (deploy/isolated-bus.sh)."""
    if not os.environ.get("AQUATRACK_ISOLATED"):
        pytest.fail("LCM udpm tests must run inside deploy/isolated-bus.sh (the README's test command does)")
    return f"udpm://239.255.76.67:{next(_ports)}?ttl=0&recv_buf_size=8388608"


@pytest.fixture
def python():
    return sys.executable


def pytest_addoption(parser):
    parser.addoption("--regen-replay", action="store_true", help="rewrite the replay tests' reference outputs")


@pytest.fixture
def regen_replay(request):
    return request.config.getoption("--regen-replay") or os.environ.get("AQUATRACK_REGEN_REPLAY") == "1"
