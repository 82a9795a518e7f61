"""The same agent code learns CartPole-v1: greedy mean return >= 475 within 100,000 steps, 2 seeds, with the
agent's one gradient step (services.dqn.learner, equal to the torch reference to 1e-5:
tests/services/dqn/test_learner.py). The two trainings run side by side (one process per core); each stops
early once solved."""
import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT


@pytest.mark.slow
def test_gymcheck_cartpole_two_seeds():
    procs = {seed: subprocess.Popen([sys.executable, "-m", "research.dqn.gymcheck", "--env", "CartPole-v1",
                                     "--steps", "100000", "--seed", str(seed)],
                                    cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
             for seed in (1, 2)}
    results = {}
    for seed, proc in procs.items():
        out, _ = proc.communicate(timeout=1500)
        assert proc.returncode == 0
        results[seed] = json.loads(out.strip().splitlines()[-1])
    for seed, r in results.items():
        assert r["steps_run"] <= 100_000 and r["episodes"] >= 20
        assert r["greedy_mean_return"] >= 475, (seed, r)


def test_gymcheck_multidiscrete_gets_one_head_per_dimension():
    from gymnasium import spaces

    from research.dqn.gymcheck import head_sizes, to_env_action

    assert head_sizes(spaces.Discrete(4)) == (4,)
    assert head_sizes(spaces.MultiDiscrete([5, 3])) == (5, 3)
    assert to_env_action(spaces.Discrete(4), __import__("numpy").array([2])) == 2
    with pytest.raises(ValueError, match="Discrete or MultiDiscrete"):
        head_sizes(spaces.Box(-1, 1, (2,)))
