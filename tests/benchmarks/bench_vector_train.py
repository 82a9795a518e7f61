"""Benchmark: the vectorised trainer against the single in-process stack, in the same run.

    .venv/bin/python -m tests.benchmarks.bench_vector_train [--frames 8000] [--learning]

1. Speed, one core each, one after the other: env frames/s with learning (shared control from the
   same pre-trained start, the PID in the outer region) of
   - the single in-process stack (research.harness.inprocess: one gradient step of 50 per frame),
   - the trainer with 1 stack and the same schedule (it is the single stack, see the tests),
   - the trainer with 8 stacks and the same schedule,
   - the trainer with 8 stacks, one gradient step of 400 every 8 frames (the same 50 samples per frame,
     an eighth of the gradient steps),
     these three with the eager torch update (tests/services/dqn/torch_update.py, the baseline);
   - the same 8 stacks and schedule on the learner (services/dqn/learner.py, the agent's gradient step);
   with the gradient steps per env frame and the batch of each. Target: >= 1,400 frames/s (issue 24).
2. The bound of an asynchronous learner on the second core (Ape-X style: actors on one core, the
   learner on the other): the 8 stacks acting without learning, and the learner's gradient steps
   (batch 50) on a full replay memory, each pinned to its own core, first alone and then both at once;
   at one gradient step per env frame such a trainer runs at most at the smaller of the two rates.
3. ``--learning``: learning per frame of experience. The same curriculum (same frames per stage)
   trained with each 8-stack schedule and by the single-stack one, two trainings side by side (one
   process each), then every policy evaluated greedily on the validation seeds.
"""
from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from research.dqn.vector_train import VectorStacks, agent_for, stack_config, validate
from research.harness.inprocess import InProcessStack
from research.statistics import column
from services.dqn.agent import DqnConfig
from services.dqn.config import ROBOT_DQN_DEFAULTS
from services.dqn.core import ControllerConfig, DqnCore
from services.mux.core import MuxConfig
from services.pid.core import PidConfig
from services.runtime.cli import OneLineParser
from tests.services.dqn import torch_update

SINGLE = {"envs": 1, "batch_size": 50, "train_every": 1}
VECTOR = {"envs": 8, "batch_size": 50, "train_every": 1}
VECTOR_BIG_BATCH = {"envs": 8, "batch_size": 400, "train_every": 8}


def speed(frames: int, start: Path, history: int) -> dict:
    torch.set_num_threads(1)
    controller = ControllerConfig(history=history, training=True, stage=2)
    mux = MuxConfig(mode="shared")
    out = {}
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_rate": 1e-4, "batch_size": 50, "train_every": 1})
    cfg = stack_config(controller, dqn, mux, PidConfig(), "random", 900)
    stack = InProcessStack(cfg, DqnCore(controller, dqn, cfg.reward, agent_for(controller, dqn, start)))
    before = stack.dqn.agent.updates
    t0 = time.perf_counter()
    for _ in range(frames):
        stack.step()
    wall = time.perf_counter() - t0
    out["single in-process stack"] = {"frames_per_s": frames / wall, "gradient_steps_per_frame":
                                      (stack.dqn.agent.updates - before) / frames, "batch": 50}
    stack.close()
    for name, schedule, fused in (("trainer, 1 stack", SINGLE, False), ("trainer, 8 stacks", VECTOR, False),
                                  ("trainer, 8 stacks, batch 400", VECTOR_BIG_BATCH, False),
                                  ("trainer, 8 stacks, fused learner (its default)", VECTOR, True)):
        dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_rate": 1e-4, "batch_size": schedule["batch_size"],
                           "train_every": schedule["train_every"]})
        agent = agent_for(controller, dqn, start)
        if fused:
            agent.prepare_learning()  # compiled (or loaded from numba's cache) outside the clock
        else:  # the eager torch update (tests/services/dqn/torch_update.py), the baseline
            agent.update = lambda memory, batch_size, agent=agent: torch_update.learn_batch(agent, memory.sample(batch_size))
        before = agent.updates
        vec = VectorStacks([stack_config(controller, dqn, mux, PidConfig(), "random", 900 + i)
                            for i in range(schedule["envs"])], agent)
        t0 = time.perf_counter()
        while vec.frames < frames:
            vec.step()
        wall = time.perf_counter() - t0
        out[name] = {"frames_per_s": vec.frames / wall, "gradient_steps_per_frame": (agent.updates - before) / vec.frames,
                     "batch": schedule["batch_size"]}
        vec.close()
    return out


def _pinned_rate(role: str, start: Path, history: int, seconds: float, core: int, result) -> None:
    """Runs the actors ("actors": 8 stacks acting, no learning; env frames/s) or the learner ("learner":
    gradient steps of batch 50; steps/s) on one core for ``seconds`` and puts the rate in ``result``."""
    os.sched_setaffinity(0, {core})
    torch.set_num_threads(1)
    controller = ControllerConfig(history=history, training=True, stage=2)
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_rate": 1e-4, "batch_size": 50, "train_every": 1})
    agent = agent_for(controller, dqn, start)
    if role == "actors":
        vec = VectorStacks([stack_config(controller, dqn, MuxConfig(mode="shared"), PidConfig(), "random", 900 + i)
                            for i in range(VECTOR["envs"])], agent, learn=False)
        step, count = vec.step, lambda: vec.frames
    else:
        rng = np.random.default_rng(0)
        while agent.memory.size < agent.memory.capacity:
            s = rng.normal(size=agent.state_dim).astype(np.float32)
            agent.memory.add(s, rng.integers(0, 9, 2), 1.0, s, False)
        step, count = agent.learn_step, lambda: agent.updates
    for _ in range(50):  # warm-up
        step()
    n0, t0 = count(), time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        step()
    result.put((role, (count() - n0) / (time.perf_counter() - t0)))


def async_bound(start: Path, history: int, seconds: float = 20.0) -> dict:
    """Actors and learner rates, alone and side by side, each pinned to its own core (2 cores needed)."""
    ctx = multiprocessing.get_context("spawn")
    out = {}
    for label, roles in (("alone", ("actors",)), ("alone", ("learner",)), ("side by side", ("actors", "learner"))):
        result = ctx.Queue()
        procs = [ctx.Process(target=_pinned_rate, args=(role, start, history, seconds, core, result))
                 for core, role in enumerate(roles)]
        [p.start() for p in procs]
        for _ in procs:
            role, rate = result.get()
            out[f"{role}, {label}"] = rate
        [p.join() for p in procs]
    return out


def learning(out: Path, history: int, seeds: list[int], trials: int, frames: int) -> dict:
    stages = ["--stage1-frames", "6000", "--stage2-frames", "30000", "--stage3-frames", "60000"]
    runs = {}
    for name, schedule, pretrain in (("single", SINGLE, 8000), ("vector", VECTOR, 8000),
                                     ("vector-b400", VECTOR_BIG_BATCH, 1000)):  # equal samples
        for seed in seeds:
            runs[(name, seed)] = (out / f"{name}-s{seed}", [
                sys.executable, "-m", "research.dqn.vector_train", "--out", str(out / f"{name}-s{seed}"),
                "--history", str(history), "--seed", str(seed), "--pretrain-steps", str(pretrain), *stages,
                *(x for k, v in schedule.items() for x in (f"--{k.replace('_', '-')}", str(v)))])
    procs = []
    for _folder, cmd in runs.values():  # two at a time: one per core
        procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL))
        if len(procs) == 2:
            [p.wait() for p in procs]
            procs = []
    [p.wait() for p in procs]
    result = {}
    for (name, seed), (folder, _) in runs.items():
        report = json.loads((folder / "train.json").read_text())
        summaries = validate(folder / "stage3.pt", history, trials, frames)
        lengths = [s["tracking_length"] for s in summaries]
        result[f"{name} seed {seed}"] = {
            "train_wall_s": sum(report[s]["wall_s"] for s in ("stage1", "pretrain", "stage2", "stage3")),
            "validation_tracking_length": column(lengths, [not s["lost_beyond_recovery"] for s in summaries]).as_dict(),
            "validation_immediate_reward_yaw": float(np.mean([s["immediate_reward_yaw"] for s in summaries]))}
    return result


def main() -> int:
    p = OneLineParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=8000, help="env frames per speed measurement")
    p.add_argument("--history", type=int, default=20)
    p.add_argument("--learning", action="store_true", help="also compare learning per frame (about 10 minutes)")
    p.add_argument("--out", type=Path, default=None, help="folder of the learning runs (default: a temporary one)")
    ns = p.parse_args()
    out = ns.out or Path(tempfile.mkdtemp())
    start = out / "start"
    subprocess.run([sys.executable, "-m", "research.dqn.vector_train", "--out", str(start), "--history",
                    str(ns.history), "--stage1-frames", "4000", "--pretrain-steps", "2000", "--stage2-frames", "0",
                    "--stage3-frames", "0"], check=True, stdout=subprocess.DEVNULL)
    fast = speed(ns.frames, start / "pretrained.pt", ns.history)
    base = fast["single in-process stack"]["frames_per_s"]
    for name, r in fast.items():
        print(f"{name:30s} {r['frames_per_s']:7.0f} env frames/s  x{r['frames_per_s'] / base:.2f}  "
              f"gradient steps/frame {r['gradient_steps_per_frame']:.3f}  batch {r['batch']}")
    result = {"speed": fast}
    if len(os.sched_getaffinity(0)) >= 2:
        bound = async_bound(start / "pretrained.pt", ns.history)
        result["async_bound"] = bound
        print(f"8 stacks acting, no learning:   alone {bound['actors, alone']:6.0f} env frames/s, beside the learner "
              f"{bound['actors, side by side']:6.0f}")
        print(f"learner (batch 50):             alone {bound['learner, alone']:6.0f} steps/s, beside the actors "
              f"{bound['learner, side by side']:6.0f}")
        print(f"asynchronous learner, 1 step/frame: at most "
              f"{min(bound['actors, side by side'], bound['learner, side by side']):.0f} env frames/s (target 1,000)")
    if ns.learning:
        result["learning"] = learning(out, ns.history, [0, 1], trials=5, frames=4500)
        for name, r in result["learning"].items():
            c = r["validation_tracking_length"]
            print(f"{name:16s} trained in {r['train_wall_s']:5.0f} s; validation tracking length {c['mean']:.0f} "
                  f"[{c['ci95'][0]:.0f}, {c['ci95'][1]:.0f}] ({c['censored']}/{c['n']} censored at 4500)")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
