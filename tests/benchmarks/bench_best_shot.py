"""Benchmark: the best-shot screen's training settings against the paper arm's, in the same run.

    .venv/bin/python -m tests.benchmarks.bench_best_shot [--steps 750] [--sizes 8 64]

One process pinned to one CPU, one torch thread. Training as the benchmark-2 arms run it (stacks at L0 and
C5+2 in turn, research.dqn.vector_train's LevelBatches, the fused learner), from a fresh agent of each
configuration under shared control (the PID holds the target in the outer region, so that an untrained net
stores a transition nearly every frame, as a trained one does in stage 3): env frames/s with learning and
gradient steps per frame for the paper arm (PAPER_ARM: one step per frame) and for each screened
configuration with other costs (research/studies/benchmark2.py SCREEN: dueling heads, 3-step returns and the
Polyak average at one step per frame, and at 0.25), with the ratio to the paper arm at the same N.
results/benchmark2/PLAN.md, issue 40 item 8.
"""
from __future__ import annotations

import json
import os
import time

import torch

from research.dqn.vector_train import PolyakAverage, agent_for, stacks_for, stage_configs
from research.studies.benchmark2 import PAPER_ARM, SCREEN
from services.dqn.agent import DqnConfig
from services.dqn.config import ROBOT_DQN_DEFAULTS
from services.dqn.core import ControllerConfig
from services.mux.core import MuxConfig
from services.runtime.cli import OneLineParser
from services.runtime.config import replace

MEASURED = ("paper", "expert", "expert-utd0.25")
"""The screen's configurations whose training costs differ (the others change only gamma, the replay's size,
the teacher, or drop one of the expert's costs)."""


def rate(name: str, n: int, steps: int) -> dict:
    cfg = replace(PAPER_ARM, envs=n, **SCREEN[name])
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_rate": cfg.learning_rate, "batch_size": cfg.batch_size,
                       "train_every": cfg.train_every, "gamma": cfg.gamma, "replay_size": cfg.replay_size,
                       "n_step": cfg.n_step, "dueling": cfg.dueling, "learning_starts": 200})
    controller = ControllerConfig(history=cfg.history, training=True, stage=2)
    agent = agent_for(controller, dqn, None)
    agent.epsilon = lambda: 0.05  # the agent's late schedule: its fresh one would explore at random
    if cfg.polyak_window_updates:
        PolyakAverage(agent, cfg.polyak_window_updates)
    vec = stacks_for("batched", stage_configs(cfg, 2, controller, dqn, MuxConfig(mode="shared")), agent)
    while vec.frames < max(400, 20 * n):  # the replay past learning_starts, the kernels compiled, outside the clock
        vec.step()
    start_frames, start_updates, t0 = vec.frames, agent.updates, time.perf_counter()
    for _ in range(steps):
        vec.step()
    wall = time.perf_counter() - t0
    done = vec.frames - start_frames
    return {"frames_per_s": done / wall, "gradient_steps_per_frame": (agent.updates - start_updates) / done}


def main() -> int:
    p = OneLineParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=750, help="frames of each env per measurement")
    p.add_argument("--sizes", type=int, nargs="+", default=[8, 64], help="envs N (8: the arms' training stacks)")
    ns = p.parse_args()
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    torch.set_num_threads(1)
    result = {"load_average_before": os.getloadavg(), "speed": {}}
    print(f"load average before: {' '.join(f'{x:.2f}' for x in result['load_average_before'])}")
    for n in ns.sizes:
        base = None
        for name in MEASURED:
            r = rate(name, n, ns.steps)
            base = base or r["frames_per_s"]
            r["ratio_to_paper"] = r["frames_per_s"] / base
            result["speed"][f"{name}, N = {n}"] = r
            print(f"{name:16s} N = {n:3d}: {r['frames_per_s']:7.0f} env frames/s with learning  "
                  f"x{r['ratio_to_paper']:.2f} of the paper arm  gradient steps/frame {r['gradient_steps_per_frame']:.3f}")
    result["load_average_after"] = os.getloadavg()
    print(f"load average after: {' '.join(f'{x:.2f}' for x in result['load_average_after'])}")
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
