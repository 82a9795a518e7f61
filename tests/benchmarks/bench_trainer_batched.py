"""Benchmark: the trainer on the batched engine against the trainer on in-process stacks, in the same run.

    .venv/bin/python -m tests.benchmarks.bench_trainer_batched [--frames 6000] [--sizes 8 32 64]

One process pinned to one CPU, one torch thread. At the paper's schedule (one gradient step of batch 50 per
env frame, the fused learner: research.dqn.vector_train's defaults), shared control from the same
pre-trained start, env frames/s with learning of
- the trainer on 8 in-process stacks (VectorStacks, --train-engine inprocess: the baseline),
- the trainer on the batched engine (BatchedStacks, --train-engine batched) with N envs for each --sizes,
and the ratio to the baseline; then where the batched trainer's time goes at the first size: acting
(the same stacks storing every transition, no learning), the agent's store, a replay sample of 50 and a
learner step (sample included) on a full replay. Target: >= 1,400 env frames/s with learning (issue 24).
"""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from research.dqn.vector_train import STAGE1_NO_LEARNING, BatchedStacks, VectorStacks, agent_for, stack_config
from services.dqn.agent import DqnConfig
from services.dqn.config import ROBOT_DQN_DEFAULTS
from services.dqn.core import ControllerConfig
from services.mux.core import MuxConfig
from services.pid.core import PidConfig
from services.runtime.cli import OneLineParser

DQN = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_rate": 1e-4, "batch_size": 50, "train_every": 1})


def configs(controller: ControllerConfig, dqn: DqnConfig, n: int):
    return [stack_config(controller, dqn, MuxConfig(mode="shared"), PidConfig(), "random", 900 + i) for i in range(n)]


def rate(stacks_class, n: int, frames: int, start: Path, controller: ControllerConfig, dqn: DqnConfig = DQN) -> dict:
    """Env frames/s and gradient steps per frame of ``frames`` env frames on n stacks."""
    agent = agent_for(controller, dqn, start)
    vec = stacks_class(configs(controller, dqn, n), agent)
    before = agent.updates
    t0 = time.perf_counter()
    while vec.frames < frames:
        vec.step()
    wall = time.perf_counter() - t0
    vec.close()
    return {"frames_per_s": vec.frames / wall, "gradient_steps_per_frame": (agent.updates - before) / vec.frames,
            "agent": agent}


def per_call_us(fn, calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls * 1e6


def breakdown(n: int, frames: int, start: Path, controller: ControllerConfig) -> dict:
    """us per env frame of acting (stores included), per store, per sample of 50, per learner step."""
    no_learning = dataclasses.replace(DQN, learning_starts=STAGE1_NO_LEARNING)
    acting = rate(BatchedStacks, n, frames, start, controller, no_learning)
    agent = acting["agent"]
    memory = agent.memory
    i = [0]

    def store():
        k = i[0] % memory.size
        i[0] += 1
        agent.store(memory.states[k], memory.actions[k], float(memory.rewards[k]), memory.next_states[k], False)

    full = agent_for(controller, DQN, start)
    while full.memory.size < full.memory.capacity:
        full.memory.add(*(getattr(memory, k)[full.memory.size % memory.size]
                          for k in ("states", "actions", "rewards", "next_states", "dones")))
    return {"acting_us_per_frame": 1e6 / acting["frames_per_s"], "store_us": per_call_us(store, 5000),
            "sample_us": per_call_us(lambda: full.memory.sample(50), 3000),
            "learner_step_us": per_call_us(full.learn_step, 2000)}


def main() -> int:
    p = OneLineParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=6000, help="env frames per measurement")
    p.add_argument("--sizes", type=int, nargs="+", default=[8, 32, 64], help="batched envs N")
    p.add_argument("--history", type=int, default=20)
    ns = p.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    torch.set_num_threads(1)
    out = Path(tempfile.mkdtemp())
    subprocess.run([sys.executable, "-m", "research.dqn.vector_train", "--out", str(out), "--history", str(ns.history),
                    "--stage1-frames", "4000", "--pretrain-steps", "2000", "--stage2-frames", "0", "--stage3-frames",
                    "0"], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    start = out / "pretrained.pt"
    controller = ControllerConfig(history=ns.history, training=True, stage=2)
    print(f"load average before: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    rate(BatchedStacks, 8, 400, start, controller)  # compiles the fused learner outside the clock
    result = {"load_average_before": os.getloadavg()}
    base = rate(VectorStacks, 8, ns.frames, start, controller)
    rows = {"in-process trainer, 8 stacks": base}
    for n in ns.sizes:
        rows[f"batched trainer, N = {n}"] = rate(BatchedStacks, n, ns.frames, start, controller)
    for name, r in rows.items():
        r.pop("agent")
        r["ratio"] = r["frames_per_s"] / base["frames_per_s"]
        print(f"{name:30s} {r['frames_per_s']:7.0f} env frames/s with learning  x{r['ratio']:.2f}  "
              f"gradient steps/frame {r['gradient_steps_per_frame']:.3f}")
    result["speed"] = rows
    parts = result["breakdown"] = {"envs": ns.sizes[0], **breakdown(ns.sizes[0], ns.frames, start, controller)}
    print(f"where the time goes (N = {ns.sizes[0]}): acting {parts['acting_us_per_frame']:.0f} us/frame (stores "
          f"included), store {parts['store_us']:.1f} us, sample of 50 {parts['sample_us']:.1f} us, learner step "
          f"{parts['learner_step_us']:.0f} us (sample included)")
    result["load_average_after"] = os.getloadavg()
    print(f"load average after: {' '.join(f'{x:.2f}' for x in result['load_average_after'])}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
