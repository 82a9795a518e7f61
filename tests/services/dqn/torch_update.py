"""The DQN's gradient step in eager torch: the reference the shipped, compiled learner (services.dqn.learner)
is checked against (tests/services/dqn/test_learner.py), itself checked by hand (test_agent.py). It works on a
DoubleDqnAgent's torch nets and optimizer, as the agent's own update did before the learner replaced it."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from services.dqn.config import bootstrap_discount


def td_targets(agent, rewards: torch.Tensor, next_states: torch.Tensor, dones: torch.Tensor) -> list[torch.Tensor]:
    """Double DQN target per head d (van Hasselt et al. 2016; the paper's update equation):
    y_d = r + gamma^n (1 - done) Q_T^d(s', argmax_a Q_C^d(s', a)), n = 1 but for n-step returns."""
    discount = bootstrap_discount(agent.config)
    with torch.no_grad():
        next_q_current = agent.q_current(next_states)  # the current net chooses the next action ...
        next_q_target = agent.q_target(next_states)    # ... and the target net values it
        return [rewards + discount * (1.0 - dones) * q_t.gather(1, q_c.argmax(dim=1, keepdim=True)).squeeze(1)
                for q_c, q_t in zip(next_q_current, next_q_target)]


def soft_update(agent) -> None:
    """theta_T <- tau theta_C + (1 - tau) theta_T (the paper's target update)."""
    with torch.no_grad():
        torch._foreach_lerp_(agent.target_params, agent.current_params, agent.config.tau)


def learn_batch(agent, batch: tuple[torch.Tensor, ...]) -> float:
    """One gradient step on ``batch`` = (states, actions [n, heads], rewards, next states, dones), as
    ReplayMemory.sample gives it: Huber loss summed over the heads, Adam, the soft target update on schedule;
    returns the loss."""
    states, actions, rewards, next_states, dones = batch
    targets = td_targets(agent, rewards, next_states, dones)
    q_all = agent.q_current(states)  # the gradient flows through this pass only
    loss = sum(F.smooth_l1_loss(q.gather(1, actions[:, d:d + 1]).squeeze(1), targets[d]) for d, q in enumerate(q_all))
    c = agent.config
    if c.lr_decay_steps > 0:
        for group in agent.optimizer.param_groups:
            group["lr"] = c.learning_rate * max(0.0, 1.0 - agent.steps / c.lr_decay_steps)
    agent.optimizer.zero_grad()
    loss.backward()
    if c.max_grad_norm > 0:
        nn.utils.clip_grad_norm_(agent.current_params, c.max_grad_norm, foreach=True)
    agent.optimizer.step()
    agent.updates += 1
    if agent.updates % c.target_update_every == 0:
        soft_update(agent)
    agent.last_loss = loss.item()
    return agent.last_loss


def learn_step(agent) -> float:
    """``learn_batch`` on a minibatch the agent's replay draws (the rows ReplayMemory.sample_indices gives)."""
    return learn_batch(agent, agent.memory.sample(agent.config.batch_size))
