import itertools
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
_ports = itertools.count(7700 + (int(_worker[2:]) * 1000 if _worker.startswith("gw") else (os.getpid() % 50) * 20))
"""udpm ports of this test process: a block of 1,000 per pytest-xdist worker (deploy/run-tests.sh runs two), so
that two workers' tests never share a bus."""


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
    parser.addoption("--fast", action="store_true",
                     help="the edit loop's lane: every test but FULL_SUITE_ONLY's (deploy/run-tests.sh --fast)")


FULL_SUITE_ONLY = {
    "tests/services/launcher/": "the stack: whole runs, every service its own process",
    "tests/research/studies/": "the campaigns' quick modes",
    "tests/research/test_quick_modes_leave_results_alone.py": "every research command's quick mode",
    "tests/test_readme_commands.py": "every README command, as written",
    "tests/replay/": "every service fed from recorded logs in its own process",
    "tests/services/tools/": "the log tools on recorded runs",
    "tests/services/runtime/test_missed_frames.py": "the flood test (fault)",
    "tests/services/runtime/test_bus_replay.py": "forged and replayed packets on the bus (fault)",
    "tests/services/sim/test_service.py": "the simulator's service on the bus",
    "tests/research/dqn/test_vector_train.py": "training runs",
    "tests/research/engine/test_plateau.py": "training to plateau, tiny",
    "tests/research/engine/test_train.py": "the batched trainer's runs",
    "tests/research/detector/test_train_cnn.py": "the CNN's training",
    "tests/research/test_jobs.py": "the worker pools",
    "tests/research/dqn/test_gymcheck.py": "training runs (CartPole)",
    "tests/services/runtime/test_bus_identity.py": "whole stacks with forged senders (fault)",
    "tests/services/runtime/test_freshness.py": "a whole stack with a hung detector (fault)",
    "tests/services/dqn/test_tensorboard.py": "a whole stack writing events",
    "tests/research/ppo/": "PPO's training runs",
    "tests/services/dqn/test_rate_policy.py": "PPO policies trained, then on the bus stack",
}
"""What `--fast` leaves out, by path prefix: the stack, campaign-quick and fault tests (issue 43). Every entry
must name a test; the full suite (CI) runs them all."""


def pytest_collection_modifyitems(config, items):
    if not config.getoption("--fast"):
        return
    def slow(item):
        return item.nodeid.startswith(tuple(FULL_SUITE_ONLY))
    whole = all(Path(a).resolve() == ROOT / "tests" for a in config.args) or not config.args
    unused = [p for p in FULL_SUITE_ONLY if not any(i.nodeid.startswith(p) for i in items)]
    if whole and unused:
        raise pytest.UsageError(f"tests/conftest.py FULL_SUITE_ONLY names no test: {', '.join(unused)}")
    config.hook.pytest_deselected(items=[i for i in items if slow(i)])
    items[:] = [i for i in items if not slow(i)]


@pytest.fixture
def regen_replay(request):
    return request.config.getoption("--regen-replay") or os.environ.get("AQUATRACK_REGEN_REPLAY") == "1"


@pytest.fixture
def one_torch_thread():
    """torch on one thread for the test (as the trainers and the engine run), restored after it."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
