"""Benchmark: Stable-Baselines3's PPO on the batched engine's VectorEnv against PPO on the single in-process env
(AquaTrack-v0), in the same run (issue 41).

    .venv/bin/python -m tests.benchmarks.bench_vector_env [--timesteps 20000] [--envs 64]

Rows: env frames per second of the VectorEnv stepped with random actions; PPO's learning (rollouts and updates,
SB3's defaults but n_steps so that a rollout holds 2,048 frames) on AquaTrack-v0 and on the VectorEnv through
``as_sb3``; and their ratio. One torch thread (as the trainers run).
"""
from __future__ import annotations

import time

import numpy as np
import torch

from services.runtime.cli import OneLineParser


def vector_fps(envs: int, frames: int) -> float:
    from research.engine.vector_env import AquaTrackVectorEnv

    env = AquaTrackVectorEnv(envs)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(frames // envs):
        env.step(rng.uniform(-1, 1, (envs, 2)).astype(np.float32))
    return frames // envs * envs / (time.perf_counter() - t0)


def ppo_fps(env, timesteps: int, n_steps: int) -> float:
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=64, seed=0, device="cpu", verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    return model.num_timesteps / (time.perf_counter() - t0)


def main() -> int:
    p = OneLineParser(prog="python -m tests.benchmarks.bench_vector_env", description=__doc__.split("\n\n")[0])
    p.add_argument("--timesteps", type=int, default=20_000)
    p.add_argument("--envs", type=int, default=64)
    ns = p.parse_args()
    torch.set_num_threads(1)
    import gymnasium

    import research.harness.gym_env  # noqa: F401  (registers AquaTrack-v0)
    from research.engine.vector_env import AquaTrackVectorEnv, as_sb3

    raw = vector_fps(ns.envs, 20_000)
    single = ppo_fps(gymnasium.make("AquaTrack-v0", action_type="multidiscrete"), min(ns.timesteps, 4096), 2048)
    batched = ppo_fps(as_sb3(AquaTrackVectorEnv(ns.envs)), ns.timesteps, max(1, 2048 // ns.envs))
    print("| what | env frames/s |", "|---|---|", f"| VectorEnv, N = {ns.envs}, random actions | {raw:,.0f} |",
          f"| SB3 PPO on AquaTrack-v0 (one in-process stack) | {single:,.0f} |",
          f"| SB3 PPO on the VectorEnv, N = {ns.envs} (as_sb3, continuous rates) | {batched:,.0f} |",
          f"| ratio, VectorEnv PPO / single-env PPO | {batched / single:.1f} |", sep="\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
