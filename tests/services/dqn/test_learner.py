"""The learner (services.dqn.learner) makes the eager torch update (tests/services/dqn/torch_update.py): from the
same weights, Adam state and batches, the same nets, target nets, Adam moments and losses after 1 and 100 steps,
to 1e-5 relative; and its kernels load from numba's cache in a later process."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from services.dqn.agent import DoubleDqnAgent, DqnConfig
from services.dqn.learner import FusedLearner
from tests.services.dqn import torch_update

STATE_DIM, N_ACTIONS = 120, (9, 9)
RTOL = 1e-5


def filled_agent(config: DqnConfig, warm_steps: int = 5) -> DoubleDqnAgent:
    """An agent with a full replay memory (rewards large enough for both Huber branches, some terminal
    transitions) that took ``warm_steps`` updates of the torch reference, so that Adam's moments and step are
    not fresh."""
    agent = DoubleDqnAgent(STATE_DIM, N_ACTIONS, config)
    rng = np.random.default_rng(3)
    while agent.memory.size < agent.memory.capacity:
        agent.memory.add(rng.normal(size=STATE_DIM).astype(np.float32), rng.integers(0, 9, 2), 3.0 * rng.normal(),
                         rng.normal(size=STATE_DIM).astype(np.float32), rng.random() < 0.1)
    for _ in range(warm_steps):
        torch_update.learn_step(agent)
    return agent


def assert_relative(actual: torch.Tensor, expected: torch.Tensor, what: str) -> None:
    gap = float((actual - expected).abs().max())
    scale = float(expected.abs().max())
    assert gap <= RTOL * scale, f"{what}: max gap {gap:.3g} > {RTOL:g} x max |expected| {scale:.3g}"


def assert_same_update(learner: FusedLearner, agent: DoubleDqnAgent) -> None:
    mirror = DoubleDqnAgent(agent.state_dim, agent.n_actions, agent.config)
    mirror.steps = agent.steps
    learner.store_into(mirror)
    assert mirror.updates == agent.updates
    for name, ours, theirs in (("q_current", mirror.q_current, agent.q_current), ("q_target", mirror.q_target, agent.q_target)):
        for (key, a), b in zip(ours.state_dict().items(), theirs.state_dict().values()):
            assert_relative(a, b, f"{name}.{key}")
    for i, (p, q) in enumerate(zip(mirror.current_params, agent.current_params)):
        mine, theirs = mirror.optimizer.state[p], agent.optimizer.state[q]
        assert float(mine["step"]) == float(theirs["step"])
        assert_relative(mine["exp_avg"], theirs["exp_avg"], f"exp_avg[{i}]")
        assert_relative(mine["exp_avg_sq"], theirs["exp_avg_sq"], f"exp_avg_sq[{i}]")
    assert mirror.optimizer.param_groups[0]["lr"] == pytest.approx(agent.optimizer.param_groups[0]["lr"], rel=1e-12)


CONFIGS = {
    "robot": DqnConfig(learning_rate=1e-4, gamma=0.95),
    # the clip active at every step, a target update every third step, a decaying step size
    "clip, sparse target updates, lr decay": DqnConfig(learning_rate=3e-4, max_grad_norm=0.05, target_update_every=3,
                                                       lr_decay_steps=5000, tau=0.01),
    # n-step returns: the bootstrap discounted by gamma^3 in both
    "3-step returns": DqnConfig(learning_rate=1e-4, gamma=0.98, n_step=3),
    # dueling heads: the shared value and the advantages' mean in the forward pass and the gradients
    "dueling": DqnConfig(learning_rate=3e-4, gamma=0.98, dueling=True),
}


@pytest.mark.parametrize("name", CONFIGS)
def test_same_update_after_1_and_100_steps(name):
    torch.set_num_threads(1)
    agent = filled_agent(CONFIGS[name])
    agent.steps = 1200  # the lr schedule's clock: the agent's stored transitions
    learner = FusedLearner.from_agent(agent)
    for step in range(1, 101):
        batch = agent.memory.sample(agent.config.batch_size)
        expected_loss = torch_update.learn_batch(agent, batch)
        loss = learner.step(batch, env_steps=agent.steps)
        assert loss == pytest.approx(expected_loss, rel=RTOL), f"loss at step {step}"
        if step in (1, 100):
            assert_same_update(learner, agent)
        agent.steps += 1


def test_the_installed_update_samples_the_agents_replay_and_its_nets_see_every_step():
    """agent.learn_step (the learner; the minibatch gathered from the replay rows the memory draws) against the
    torch reference's from the same start: the same 50 updates; between steps the agent's own nets already hold
    the learner's weights (shared memory), with no sync."""
    torch.set_num_threads(1)
    config = CONFIGS["robot"]
    torch_agent, fused_agent = filled_agent(config), filled_agent(config)
    for _ in range(50):
        assert fused_agent.learn_step() == pytest.approx(torch_update.learn_step(torch_agent), rel=RTOL)
    probe = torch.from_numpy(fused_agent.memory.states[:8])
    with torch.no_grad():
        for ours, theirs in zip(fused_agent.q_current(probe), torch_agent.q_current(probe)):
            assert_relative(ours, theirs, "Q of the fused agent's own net, unsynced")
    assert fused_agent.updates == torch_agent.updates == 55
    fused_agent.sync()
    assert_same_update(fused_agent._learner.learner, torch_agent)


def test_argmax_ties_go_to_the_first_action_as_in_torch():
    """Two actions of head 0 with the same weights in the current net (an exact tie, the maximum for every
    next state) and different values in the target net: both pick the first."""
    torch.set_num_threads(1)
    agent = filled_agent(DqnConfig(learning_rate=1e-4), warm_steps=0)
    head_c, head_t = agent.q_current.heads[0], agent.q_target.heads[0]
    with torch.no_grad():
        head_c.weight[3] = head_c.weight[0]
        head_c.bias[0] = head_c.bias[3] = 50.0
        head_t.bias[3] += 5.0
    batch = agent.memory.sample(agent.config.batch_size)
    with torch.no_grad():
        q0 = agent.q_current(batch[3])[0]
    assert torch.equal(q0[:, 0], q0[:, 3]) and bool((q0.argmax(dim=1) == 0).all())
    learner = FusedLearner.from_agent(agent)
    assert learner.step(batch) == pytest.approx(torch_update.learn_batch(agent, batch), rel=RTOL)
    assert_same_update(learner, agent)


def test_store_into_a_fresh_agent_and_back():
    agent = filled_agent(DqnConfig(), warm_steps=2)
    learner = FusedLearner.from_agent(agent)
    fresh = DoubleDqnAgent(STATE_DIM, N_ACTIONS, DqnConfig(seed=7))
    learner.store_into(fresh)
    again = FusedLearner.from_agent(fresh)
    for field in ("params", "target", "exp_avg", "exp_avg_sq"):
        np.testing.assert_array_equal(getattr(again, field), getattr(learner, field))
    assert (again.adam_steps, again.updates) == (learner.adam_steps, learner.updates) == (2, 2)


def test_without_torchs_sgemm_the_kernels_take_numpys_blas_for_the_same_update(monkeypatch):
    """SGEMM 0 (a torch without the MKL export): the matmuls go through numpy's BLAS, the same 20 updates."""
    from services.dqn import learner as learner_module

    torch.set_num_threads(1)
    agent = filled_agent(CONFIGS["robot"])
    batches = [agent.memory.sample(agent.config.batch_size) for _ in range(20)]
    blas, mkl = FusedLearner.from_agent(agent), FusedLearner.from_agent(agent)
    for batch in batches:
        monkeypatch.setattr(learner_module, "SGEMM", 0)
        loss = blas.step(batch)
        monkeypatch.undo()
        assert loss == pytest.approx(mkl.step(batch), rel=RTOL)
    for field in ("params", "target", "exp_avg", "exp_avg_sq"):
        np.testing.assert_allclose(getattr(blas, field), getattr(mkl, field), rtol=RTOL, atol=1e-7)


CACHE_CHECK = """
from services.dqn.config import DqnConfig
from services.dqn.learner import FusedLearner, _fused_step
FusedLearner(12, (3, 2), DqnConfig(hidden_sizes=(8,))).compile()
print(sum(_fused_step.stats.cache_hits.values()), sum(_fused_step.stats.cache_misses.values()))
"""


def test_a_later_process_loads_the_step_from_numbas_cache(tmp_path):
    """The first process compiles the step and writes numba's cache; the next one loads it (a cache hit, no
    miss), which is what keeps a later DQN service's start short (tests/benchmarks/bench_learner.py times it)."""
    import os
    import subprocess
    import sys

    from tests.conftest import ROOT

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    runs = [subprocess.run([sys.executable, "-c", CACHE_CHECK], cwd=ROOT, env=env, capture_output=True, text=True,
                           timeout=300) for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr + runs[1].stderr
    assert [r.stdout.split() for r in runs] == [["0", "1"], ["1", "0"]]
    assert any(tmp_path.rglob("*.nbi")), "no index file in the cache folder"
