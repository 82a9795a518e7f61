"""Trains the project's DoubleDqnAgent on a gymnasium env and prints JSON with the greedy mean return.

    python -m research.dqn.gymcheck --env CartPole-v1 --steps 100000 --seed 1

Discrete action spaces get one Q head; MultiDiscrete get one head per dimension (action branching, as
the robot controller). Defaults are tuned for CartPole (the RL Baselines3 Zoo's DQN settings: 256x256,
lr 2.3e-3, batch 64, train every 256 steps with 128 gradient steps, hard target copy per phase);
every one of them is a flag. The step size falls linearly to zero over --lr-decay-steps (default: the
run's length). DQN on CartPole is known to forget a solved policy late in training, so every
--eval-every steps a greedy check (its own seeds) keeps the best weights and training stops once the
check reaches the env's reward threshold; the final figure is a fresh greedy evaluation on other
seeds, after that selection.
"""
from __future__ import annotations

import argparse
import json
import time

import gymnasium
import numpy as np
import torch
from gymnasium import spaces

from services.dqn.agent import DoubleDqnAgent, DqnConfig
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import add_config_args, config_from_args

CARTPOLE_DEFAULTS = dict(learning_rate=2.3e-3, tau=1.0, target_update_every=128, batch_size=64,
                         replay_size=100_000, learning_starts=1000, train_every=256, gradient_steps=128,
                         epsilon_start=1.0, epsilon_end=0.04, epsilon_decay_steps=16_000, hidden_sizes=(256, 256),
                         lr_decay_steps=None)


def head_sizes(space) -> tuple[int, ...]:
    if isinstance(space, spaces.Discrete):
        return (int(space.n),)
    if isinstance(space, spaces.MultiDiscrete):
        return tuple(int(n) for n in space.nvec)
    raise ValueError(f"gymcheck needs a Discrete or MultiDiscrete action space, got {space}")


def to_env_action(space, actions: np.ndarray):
    return int(actions[0]) if isinstance(space, spaces.Discrete) else actions.copy()


def evaluate(agent: DoubleDqnAgent, env_id: str, episodes: int, seed: int) -> list[float]:
    env = gymnasium.make(env_id)
    returns = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        total, done = 0.0, False
        while not done:
            actions, _ = agent.act(np.asarray(obs, np.float32).ravel(), epsilon=0.0)
            obs, r, term, trunc, _ = env.step(to_env_action(env.action_space, actions))
            total += float(r)
            done = term or trunc
        returns.append(total)
    env.close()
    return returns


def train(env_id: str, steps: int, config: DqnConfig, eval_every: int = 0, select_episodes: int = 10,
          solved_return: float | None = None) -> tuple[DoubleDqnAgent, dict]:
    """Trains; every ``eval_every`` steps a greedy check on ``select_episodes`` episodes (seeds apart
    from the final evaluation's) keeps the best weights, and training stops once that check reaches
    ``solved_return``. Returns the agent holding the selected weights and what the selection saw."""
    env = gymnasium.make(env_id)
    state_dim = int(np.prod(env.observation_space.shape))
    agent = DoubleDqnAgent(state_dim, head_sizes(env.action_space), config)
    obs, _ = env.reset(seed=config.seed)
    env.action_space.seed(config.seed)
    obs = np.asarray(obs, np.float32).ravel()
    best = {"return": -np.inf, "step": 0, "weights": None, "stopped_early": False}
    for step in range(1, steps + 1):
        actions, _ = agent.act(obs, agent.epsilon())
        next_obs, reward, terminated, truncated, _ = env.step(to_env_action(env.action_space, actions))
        next_obs = np.asarray(next_obs, np.float32).ravel()
        # bootstrap through time-limit truncation, not through termination
        agent.observe(obs, actions, float(reward), next_obs, terminated)
        if terminated or truncated:
            next_obs, _ = env.reset()
            next_obs = np.asarray(next_obs, np.float32).ravel()
        obs = next_obs
        if eval_every and step % eval_every == 0 and agent.updates:
            score = float(np.mean(evaluate(agent, env_id, select_episodes, seed=5_000 + config.seed)))
            if score > best["return"]:
                best.update({"return": score, "step": step,
                             "weights": {k: v.clone() for k, v in agent.q_current.state_dict().items()}})
            if solved_return is not None and score >= solved_return:
                best["stopped_early"] = True
                break
    env.close()
    if best["weights"] is not None:
        agent.q_current.load_state_dict(best["weights"])
    return agent, {"selected_at_step": best["step"], "selection_return": best["return"],
                   "stopped_early": best["stopped_early"], "steps_run": step}


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m research.dqn.gymcheck", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--env", default="CartPole-v1",
                        help="gymnasium env id (AquaTrack-v0: the project task, research.harness.gym_env)")
    parser.add_argument("--steps", type=int, default=100_000, help="training environment steps")
    parser.add_argument("--eval-episodes", type=int, default=20, help="greedy evaluation episodes at the end")
    parser.add_argument("--eval-every", type=int, default=10_000,
                        help="steps between greedy selection checks that keep the best weights (0: off, last weights)")
    parser.add_argument("--select-episodes", type=int, default=10, help="episodes of each selection check")
    parser.add_argument("--solved-return", type=float, default=None,
                        help="stop once a selection check reaches this mean return (not given: the env's reward threshold)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    add_config_args(parser, DqnConfig)
    parser.set_defaults(**CARTPOLE_DEFAULTS)
    ns = parser.parse_args(argv)
    torch.set_num_threads(ns.threads)
    if ns.env.startswith("AquaTrack"):
        import research.harness.gym_env  # noqa: F401  registers the env
    if ns.lr_decay_steps is None:  # default: decay over the whole run
        ns.lr_decay_steps = ns.steps
    config = config_from_args(DqnConfig, ns)
    solved = ns.solved_return
    if solved is None:
        solved = gymnasium.spec(ns.env).reward_threshold
    t0 = time.perf_counter()
    agent, selection = train(ns.env, ns.steps, config, ns.eval_every, ns.select_episodes, solved)
    train_s = time.perf_counter() - t0
    returns = evaluate(agent, ns.env, ns.eval_episodes, seed=10_000 + config.seed)
    print(json.dumps({"env": ns.env, "seed": config.seed, "steps": ns.steps, "updates": agent.updates,
                      "greedy_mean_return": float(np.mean(returns)), "greedy_min_return": float(np.min(returns)),
                      "episodes": len(returns), "train_time_s": round(train_s, 1), **selection}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "gymcheck"))
