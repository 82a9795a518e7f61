"""The fused learner makes DoubleDqnAgent's own update: from the same weights, Adam state and batches, the
same nets, target nets, Adam moments and losses after 1 and 100 steps, to 1e-5 relative."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from research.engine.learner import FusedLearner, install_fused
from services.dqn.agent import DoubleDqnAgent, DqnConfig

STATE_DIM, N_ACTIONS = 120, (9, 9)
RTOL = 1e-5


def filled_agent(config: DqnConfig, warm_steps: int = 5) -> DoubleDqnAgent:
    """An agent with a full replay memory (rewards large enough for both Huber branches, some terminal
    transitions) that took ``warm_steps`` updates, so that Adam's moments and step are not fresh."""
    agent = DoubleDqnAgent(STATE_DIM, N_ACTIONS, config)
    rng = np.random.default_rng(3)
    while agent.memory.size < agent.memory.capacity:
        agent.memory.add(rng.normal(size=STATE_DIM).astype(np.float32), rng.integers(0, 9, 2), 3.0 * rng.normal(),
                         rng.normal(size=STATE_DIM).astype(np.float32), rng.random() < 0.1)
    for _ in range(warm_steps):
        agent.learn_step()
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
        expected_loss = agent.learn_batch(batch)
        loss = learner.step(batch, env_steps=agent.steps)
        assert loss == pytest.approx(expected_loss, rel=RTOL), f"loss at step {step}"
        if step in (1, 100):
            assert_same_update(learner, agent)
        agent.steps += 1


def test_the_installed_update_samples_the_agents_replay_and_its_nets_see_every_step():
    """agent.learn_step through FusedUpdate (the minibatch gathered from the replay rows the memory draws)
    against the torch agent's learn_step from the same start: the same 50 updates; between steps the agent's
    own nets already hold the learner's weights (shared memory), with no sync."""
    torch.set_num_threads(1)
    config = CONFIGS["robot"]
    torch_agent, fused_agent = filled_agent(config), filled_agent(config)
    update = install_fused(fused_agent)
    for _ in range(50):
        assert fused_agent.learn_step() == pytest.approx(torch_agent.learn_step(), rel=RTOL)
    probe = torch.from_numpy(fused_agent.memory.states[:8])
    with torch.no_grad():
        for ours, theirs in zip(fused_agent.q_current(probe), torch_agent.q_current(probe)):
            assert_relative(ours, theirs, "Q of the fused agent's own net, unsynced")
    assert fused_agent.updates == torch_agent.updates == 55
    update.sync()
    assert_same_update(update.learner, torch_agent)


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
    assert learner.step(batch) == pytest.approx(agent.learn_batch(batch), rel=RTOL)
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
