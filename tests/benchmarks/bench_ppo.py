"""Benchmark: PPO's training speed on the batched engine, Stable-Baselines3 (torch) against SBX (JAX), in the
same run, beside the engine's own rate with random actions (the ceiling).

    .venv/bin/python -m tests.benchmarks.bench_ppo [--rollouts 4] [--envs 64]

One process pinned to one CPU, one torch thread. research.ppo.train's settings (64 envs at L0 and C5+2 in turn,
256 frames per env per rollout, minibatch 4,096, 10 epochs, 128 x 128 tanh actor and critic): env frames/s with
learning of each learner over ``--rollouts`` rollouts after one outside the clock (compilation, first
allocations), and the ratio to the engine stepping random actions. SBX is measured where it is installed (it
is not a project dependency: pip install sbx-rl into a separate environment that sees the project's).
issue 41 item 2 ("SB3 or SBX, whichever trains faster here, measured").
"""
from __future__ import annotations

import json
import os
import time

import numpy as np
import torch

from research.engine.vector_env import AquaTrackVectorEnv, as_sb3
from research.ppo.train import PpoConfig, make_model
from services.runtime.cli import OneLineParser


def env_for(cfg: PpoConfig):
    env = as_sb3(AquaTrackVectorEnv(cfg.envs, cfg.history, "continuous", levels=cfg.levels))
    env.seed(12_345)
    return env


def engine_rate(cfg: PpoConfig, frames: int) -> float:
    env = env_for(cfg)
    env.reset()
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(frames // cfg.envs):
        env.step_async(rng.uniform(-1, 1, (cfg.envs, 2)).astype(np.float32))
        env.step_wait()
    return frames / (time.perf_counter() - t0)


def learner_rate(model, cfg: PpoConfig, rollouts: int) -> float:
    per_rollout = cfg.n_steps * cfg.envs
    model.learn(total_timesteps=per_rollout)  # compiles and allocates outside the clock
    t0 = time.perf_counter()
    model.learn(total_timesteps=rollouts * per_rollout, reset_num_timesteps=False)
    return rollouts * per_rollout / (time.perf_counter() - t0)


def sbx_model(cfg: PpoConfig, env):
    import flax.linen as nn
    from sbx import PPO

    return PPO("MlpPolicy", env, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
               n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
               ent_coef=cfg.ent_coef, seed=0, verbose=0,
               policy_kwargs={"net_arch": {"pi": list(cfg.hidden_sizes), "vf": list(cfg.hidden_sizes)},
                              "activation_fn": nn.tanh})


def main() -> int:
    p = OneLineParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rollouts", type=int, default=4, help="rollouts measured per learner")
    p.add_argument("--envs", type=int, default=64)
    ns = p.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    torch.set_num_threads(1)
    cfg = PpoConfig(envs=ns.envs)
    result = {"load_average_before": os.getloadavg()}
    print(f"load average before: {' '.join(f'{x:.2f}' for x in result['load_average_before'])}")
    ceiling = result["engine_random_actions"] = engine_rate(cfg, ns.rollouts * cfg.n_steps * cfg.envs // 2)
    print(f"engine, random actions       {ceiling:8.0f} env frames/s (the ceiling)")
    rows = {"stable-baselines3 PPO": lambda env: make_model(cfg, env), "sbx PPO": lambda env: sbx_model(cfg, env)}
    for name, build in rows.items():
        try:
            model = build(env_for(cfg))
        except ImportError as exc:
            print(f"{name:28s} not installed here ({exc.name})")
            continue
        rate = learner_rate(model, cfg, ns.rollouts)
        result[name] = {"frames_per_s": rate, "of_ceiling": rate / ceiling}
        print(f"{name:28s} {rate:8.0f} env frames/s with learning  x{rate / ceiling:.2f} of the ceiling")
    result["load_average_after"] = os.getloadavg()
    print(f"load average after: {' '.join(f'{x:.2f}' for x in result['load_average_after'])}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
