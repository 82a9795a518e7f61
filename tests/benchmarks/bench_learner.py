"""Benchmark: the learner (services.dqn.learner) against the eager torch update, batch 50; and what its
compile costs a starting DQN service, cold and from numba's cache.

    .venv/bin/python -m tests.benchmarks.bench_learner [--rounds 8] [--steps 300] [--history 20] [--core 1]

One process pinned to one core, one torch thread. Interleaved blocks, round after round (this machine's
speed drifts by tens of percent within minutes): the eager update (tests/services/dqn/torch_update.py,
the baseline), the learner's step on the same pre-sampled batches, and the core's float32
matmul speed (torch.mm into a preallocated output, MKL, on the update's layer shapes). The compute bound
is the update's FLOP count (three forward passes: the batch and, for the double-DQN target, the next
states through both nets; the backward of the batch) at that speed; the fraction is bound / fused time.
Medians over the rounds. Issue 24 item 3 asks >= 1,400 gradient steps/s (2,000 the goal).

The start: a fresh process makes a learning agent as the DQN service does (import, agent, prepare_learning, one
step), against the same process without the learner (the optimizer alone, what a start cost before the learner
shipped), with numba's cache emptied first and then filled; issue 43 asks the cached start to add at most 1 s.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

from services.dqn.agent import DoubleDqnAgent
from services.dqn.config import ROBOT_DQN_DEFAULTS, DqnConfig
from services.dqn.learner import HAVE_MKL, FusedLearner
from services.runtime.cli import OneLineParser
from tests.conftest import ROOT
from tests.services.dqn import torch_update

N_ACTIONS = (9, 9)


def update_flops(dims: list[int], batch: int) -> int:
    """Forward of the batch, its backward (weight gradients everywhere, input gradients but the first
    layer's), and two forwards of the next states: 3 + 1 forwards' worth plus the input gradients."""
    pairs = list(zip(dims[:-1], dims[1:]))
    forward = 2 * batch * sum(i * o for i, o in pairs)
    return 4 * forward + 2 * batch * sum(i * o for i, o in pairs[1:])


def matmul_gflops(dims: list[int], batch: int, reps: int = 400) -> float:
    """The core's float32 GFLOP/s on the update's layer shapes: [batch, in] @ [in, out], MKL, no allocation."""
    shapes = [(torch.randn(batch, i), torch.randn(i, o), torch.empty(batch, o)) for i, o in zip(dims[:-1], dims[1:])]
    for a, b, c in shapes:
        torch.mm(a, b, out=c)
    t0 = time.perf_counter()
    for _ in range(reps):
        for a, b, c in shapes:
            torch.mm(a, b, out=c)
    wall = time.perf_counter() - t0
    return reps * 2 * batch * sum(i * o for i, o in zip(dims[:-1], dims[1:])) / wall / 1e9


def timed(fn, batches, steps: int) -> float:
    """Seconds per call of fn(batch) over ``steps`` calls, cycling through ``batches``."""
    t0 = time.perf_counter()
    for k in range(steps):
        fn(batches[k % len(batches)])
    return (time.perf_counter() - t0) / steps


START = """
import sys, time
t0 = time.perf_counter()
import numpy as np
from services.dqn.agent import DoubleDqnAgent
from services.dqn.config import ROBOT_DQN_DEFAULTS, DqnConfig
agent = DoubleDqnAgent(120, (9, 9), DqnConfig(**{**ROBOT_DQN_DEFAULTS, "batch_size": 50}))
for i in range(60):
    agent.memory.add(np.zeros(120, np.float32), np.zeros(2, np.int64), 0.0, np.zeros(120, np.float32), False)
if sys.argv[1] == "learner":
    agent.prepare_learning()
    agent.learn_step()
else:
    _ = agent.optimizer
print(time.perf_counter() - t0)
"""


def start_costs() -> dict:
    """Seconds from a fresh process's first statement to a learning agent ready (START), median of 3 each:
    without the learner, with it and numba's cache empty (the first start), with the cache filled."""
    def once(kind: str, cache: str) -> float:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "OMP_NUM_THREADS": "1"}
        out = subprocess.run([sys.executable, "-c", START, kind], cwd=ROOT, env=env, capture_output=True, text=True,
                             check=True)
        return float(out.stdout.split()[-1])

    with tempfile.TemporaryDirectory() as cache:
        cold = once("learner", cache)
        cached = statistics.median(once("learner", cache) for _ in range(3))
        without = statistics.median(once("optimizer", cache) for _ in range(3))
    return {"without_learner_s": without, "cold_s": cold, "cached_s": cached}


def main() -> int:
    p = OneLineParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=8, help="interleaved rounds (baseline, fused, matmul each)")
    p.add_argument("--steps", type=int, default=300, help="gradient steps per block")
    p.add_argument("--history", type=int, default=20, help="history H: the state has 6 H inputs")
    p.add_argument("--core", type=int, default=1, help="core to pin to (-1: no pinning)")
    ns = p.parse_args()
    if ns.core >= 0 and hasattr(os, "sched_setaffinity") and ns.core in os.sched_getaffinity(0):
        os.sched_setaffinity(0, {ns.core})
    torch.set_num_threads(1)
    state_dim = 6 * ns.history
    config = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_rate": 1e-4, "batch_size": 50})
    agent = DoubleDqnAgent(state_dim, N_ACTIONS, config)
    rng = np.random.default_rng(0)
    while agent.memory.size < agent.memory.capacity:
        agent.memory.add(rng.normal(size=state_dim).astype(np.float32), rng.integers(0, 9, 2), rng.normal(),
                         rng.normal(size=state_dim).astype(np.float32), rng.random() < 0.05)
    batches = [agent.memory.sample(config.batch_size) for _ in range(64)]
    eager_step = lambda batch: torch_update.learn_batch(agent, batch)  # noqa: E731
    for b in batches[:20]:  # warm-up of the eager path (and Adam's state)
        eager_step(b)
    t0 = time.perf_counter()
    learner = FusedLearner.from_agent(agent)
    learner.step(batches[0])
    compile_s = time.perf_counter() - t0
    dims = [state_dim, *config.hidden_sizes, sum(N_ACTIONS)]
    flops = update_flops(dims, config.batch_size)
    eager, fused, gflops = [], [], []
    for _ in range(ns.rounds):
        eager.append(timed(eager_step, batches, ns.steps))
        fused.append(timed(learner.step, batches, ns.steps))
        gflops.append(matmul_gflops(dims, config.batch_size))
    e, f, g = statistics.median(eager), statistics.median(fused), statistics.median(gflops)
    bound = flops / (g * 1e9)
    print(f"state {state_dim}, trunk {list(config.hidden_sizes)}, heads {list(N_ACTIONS)}, batch {config.batch_size}; "
          f"{ns.rounds} rounds of {ns.steps} steps; matmuls through {'MKL (torch sgemm_)' if HAVE_MKL else 'numpy BLAS'}; "
          f"first fused step (numba compile) {compile_s:.1f} s")
    print(f"eager torch update (baseline) {e * 1e6:7.0f} us/step {1 / e:6.0f} steps/s  (rounds {min(eager) * 1e6:.0f}-"
          f"{max(eager) * 1e6:.0f} us)")
    print(f"fused learner                 {f * 1e6:7.0f} us/step {1 / f:6.0f} steps/s  (rounds {min(fused) * 1e6:.0f}-"
          f"{max(fused) * 1e6:.0f} us)  x{e / f:.2f} the baseline")
    print(f"core float32 matmul            {g:6.1f} GFLOP/s (rounds {min(gflops):.1f}-{max(gflops):.1f}); update "
          f"{flops / 1e6:.2f} MFLOP -> compute bound {bound * 1e6:.0f} us/step ({1 / bound:.0f} steps/s); fused learner at "
          f"{bound / f:.0%} of the bound")
    start = start_costs()
    print(f"a learning DQN's start (import, agent, prepare_learning, one step) in a fresh process: "
          f"{start['without_learner_s']:.2f} s without the learner (the baseline), {start['cold_s']:.2f} s with it "
          f"compiling, {start['cached_s']:.2f} s from numba's cache: +{start['cached_s'] - start['without_learner_s']:.2f} s "
          "(issue 43: at most +1 s)")
    print(json.dumps({"start": start, "eager_us": e * 1e6, "fused_us": f * 1e6, "speedup": e / f, "gflops": g,
                      "update_mflop": flops / 1e6,
                      "bound_us": bound * 1e6, "fraction_of_bound": bound / f, "compile_s": compile_s,
                      "rounds": {"eager_us": [x * 1e6 for x in eager], "fused_us": [x * 1e6 for x in fused], "gflops": gflops}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
