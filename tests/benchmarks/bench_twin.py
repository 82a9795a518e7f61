"""Benchmark: the batched twin (research/engine/twin.py BatchedWorld) against the PyBullet SimCore, one core.

    .venv/bin/python -m tests.benchmarks.bench_twin [--frames 2000] [--sizes 1 64 256 1024]

Prints env frames/s of BatchedWorld at each N (observe() and step(commands) per frame: the swimmer,
water, diver and the oracle's noise-free geometry) beside SimCore's frames/s measured in the same run,
two ways: the same work (state, target view, command, advance) and the full oracle-mode frame
(outputs() with the oracle's noisy detections and the messages, as the stack runs it), and the ratios;
then the whole loop of a greedy evaluation at N >= 64 (BatchedWorld with the oracle's error model and
research.engine.control.BatchControl with a greedy DQN).
Pinned to one CPU, one thread for numpy, BLAS and numba. The issue's target: >= 20,000 env frames/s at
N >= 256 (greedy evaluation; the policy's cost is not in this figure).
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import aquatrack  # noqa: E402
from research.engine.twin import BatchedWorld  # noqa: E402
from services.runtime.cli import OneLineParser  # noqa: E402
from sim.core import SimConfig, SimCore, WorldParams  # noqa: E402
from sim.dynamics import JIT  # noqa: E402


def commands(frames: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.tanh(np.cumsum(rng.normal(0.0, 0.05, (frames, n, 5)), axis=0)) * np.array([1.0, 0.2, 0.3, 0.6, 0.3])


def simcore_fps(frames: int, full: bool) -> float:
    core = SimCore(WorldParams(sim=SimConfig(scenario="random", seed=1)))
    cmds = commands(frames, 1)
    cmd = aquatrack.robot_cmd_t()
    t0 = time.perf_counter()
    for k in range(frames):
        if full:
            core.outputs()
        else:
            state = core.swimmer.state()
            core.camera.target_view(state, core.diver.pose)
        cmd.speed_m_s, cmd.roll_rate_rad_s, cmd.pitch_rate_rad_s, cmd.yaw_rate_rad_s, cmd.heave_m_s = cmds[k, 0]
        core.apply_command(cmd)
        core.advance()
    fps = frames / (time.perf_counter() - t0)
    core.close()
    return fps


def twin_fps(n: int, frames: int) -> float:
    world = BatchedWorld(n, list(range(n)), WorldParams(sim=SimConfig(scenario="random")))
    cmds = commands(frames, n)
    world.step(cmds[0])  # compiled already (numba's cache), warm
    t0 = time.perf_counter()
    for k in range(frames):
        world.observe()
        world.step(cmds[k])
    return n * frames / (time.perf_counter() - t0)


def greedy_fps(n: int, frames: int) -> float:
    """The whole loop, greedy evaluation: BatchedWorld with the oracle's error model, then
    research.engine.control.BatchControl (SORT paper mode, PID, spiral, greedy DQN on an untrained
    agent, mux, reward, metrics and the lost-target rule, restarting lost envs' scenarios)."""
    import torch

    from research.engine.control import BatchControl, ControlConfig
    from research.harness.inprocess import StackConfig
    from services.dqn.agent import DoubleDqnAgent
    from services.dqn.core import ControllerConfig

    torch.set_num_threads(1)
    cfg = StackConfig(controller=ControllerConfig(training=False))
    agent = DoubleDqnAgent(cfg.controller.history * 6, (cfg.controller.n_yaw_levels, cfg.controller.n_pitch_levels), cfg.dqn)
    seeds = list(range(n))
    world = BatchedWorld(n, seeds, WorldParams(sim=SimConfig(scenario="random")))
    control = BatchControl(ControlConfig.from_stack(cfg), seeds, agent)

    def frame():
        obs = world.observe()
        dets = world.detect(obs.view)
        padded = np.full((n, max(1, max(len(d) for d in dets)), 5), np.nan)
        for i, d in enumerate(dets):
            if d:
                padded[i, :len(d)] = d
        out = control.step(padded, world.utime, -obs.position_m[:, 2])
        world.step(np.column_stack([out.speed, np.zeros(n), out.pitch, out.yaw, out.heave]))
        if out.lost_now.any():
            lost = np.flatnonzero(out.lost_now)
            world.reset(out.reset_seeds[lost], rows=lost)

    frame()
    t0 = time.perf_counter()
    for _ in range(frames):
        frame()
    return n * frames / (time.perf_counter() - t0)


def main(argv=None) -> dict:
    parser = OneLineParser(prog="python -m tests.benchmarks.bench_twin", description=__doc__)
    parser.add_argument("--frames", type=int, default=2000, help="frames of SimCore; the twin runs about "
                        "max(20, frames * 64 / N) frames per size")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 256, 1024])
    ns = parser.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    BatchedWorld(1, [0]).step(np.zeros((1, 5)))  # compile or load the kernels before timing
    out = {"numba": JIT, "simcore_same_work_fps": simcore_fps(ns.frames, full=False),
           "simcore_oracle_outputs_fps": simcore_fps(ns.frames, full=True), "twin_env_fps": {}}
    print(f"kernels numba-compiled: {JIT}")
    print(f"SimCore (PyBullet stack's simulator), state + target view + command + advance: "
          f"{out['simcore_same_work_fps']:9.0f} frames/s")
    print(f"SimCore, full oracle-mode frame (outputs() with noisy detections and messages): "
          f"{out['simcore_oracle_outputs_fps']:9.0f} frames/s")
    for n in ns.sizes:
        fps = twin_fps(n, max(20, ns.frames * 64 // max(n, 64)))
        out["twin_env_fps"][n] = fps
        print(f"BatchedWorld N = {n:5d}: {fps:10.0f} env frames/s  = {fps / out['simcore_same_work_fps']:6.1f} x SimCore "
              f"(same work), {fps / out['simcore_oracle_outputs_fps']:6.1f} x SimCore (full frame)")
    out["greedy_env_fps"] = {}
    for n in [k for k in ns.sizes if k >= 64]:
        fps = greedy_fps(n, max(20, ns.frames * 16 // n))
        out["greedy_env_fps"][n] = fps
        print(f"greedy evaluation (world + oracle + SORT, PID, spiral, greedy DQN, mux, reward, lost rule) N = {n:5d}: "
              f"{fps:9.0f} env frames/s")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
