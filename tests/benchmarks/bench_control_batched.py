"""Benchmark: the batched control side (research.engine.control.BatchControl: tracker, PID, spiral, greedy
DQN forward + argmax, mux, metrics) in env frames/s at N = 1, 256 and 1024, beside the scalar cores
(N InProcessStacks' detector, PID, spiral, DQN and mux, without the simulator) in the same run.

    .venv/bin/python -m tests.benchmarks.bench_control_batched [--quick]

One core: torch and the BLAS libraries get one thread. Default stack: shared mode (exploration draws),
H = 20, the service's 128 x 128 network. The observations: one diver box per env with jitter, 8% misses,
loss bursts and 0.15 false positives per frame (tests/research/engine/test_control.py's mix, vectorised).
Target (issue 24): >= 20,000 env frames/s at N >= 256.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from research.engine.control import BatchControl, ControlConfig  # noqa: E402
from research.harness.inprocess import StackConfig  # noqa: E402
from services.dqn.agent import DoubleDqnAgent  # noqa: E402
from services.dqn.core import ControllerConfig  # noqa: E402
from services.runtime.cli import OneLineParser  # noqa: E402
from tests.research.engine.test_control import FRAME_US, H, W, scalar_stacks  # noqa: E402


def streams(n: int, frames: int, seed: int = 0):
    """(frames, n, 2, 5) detection rows (the diver's, a false positive's; NaN: none) and (frames, n) utime."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None]
    xc = 0.9 * np.sin(2 * np.pi * t / rng.uniform(150, 400, n) + rng.uniform(0, 6, n))
    yc = 0.7 * np.sin(2 * np.pi * t / rng.uniform(200, 500, n) + rng.uniform(0, 6, n))
    area = 0.04 + 0.03 * np.sin(2 * np.pi * t / rng.uniform(300, 600, n))
    visible = rng.random((frames, n)) > 0.08
    visible &= (np.sin(2 * np.pi * t / rng.uniform(300, 900, n) + rng.uniform(0, 6, n)) < 0.95)  # loss bursts
    u, v, s = (xc + 1) * W / 2, (yc + 1) * H / 2, area * W * H
    w, h = np.sqrt(s * 1.3), np.sqrt(s / 1.3)
    box = np.stack([u - w / 2, v - h / 2, u + w / 2, v + h / 2], axis=-1) + rng.normal(0, 2.0, (frames, n, 4))
    box[..., [0, 2]] = np.clip(box[..., [0, 2]], 0, W)
    box[..., [1, 3]] = np.clip(box[..., [1, 3]], 0, H)
    conf = np.clip(rng.normal(0.8, 0.1, (frames, n)), 0.05, 1.0)
    dets = np.full((frames, n, 2, 5), np.nan)
    dets[:, :, 0] = np.where(visible[..., None], np.concatenate([box, conf[..., None]], axis=-1), np.nan)
    fp = rng.random((frames, n)) < 0.15
    fw, fh = rng.uniform(8, 40, (frames, n)), rng.uniform(8, 40, (frames, n))
    fx, fy = rng.uniform(0, 1, (frames, n)) * (W - fw), rng.uniform(0, 1, (frames, n)) * (H - fh)
    fp_rows = np.stack([fx, fy, fx + fw, fy + fh, rng.uniform(0.25, 0.45, (frames, n))], axis=-1)
    dets[:, :, 1] = np.where(fp[..., None], fp_rows, np.nan)
    utime = 1_000_000 + np.arange(frames)[:, None] * FRAME_US + np.zeros(n, np.int64)
    return dets, utime.astype(np.int64)


def batched_fps(cfg: StackConfig, agent, n: int, frames: int, warmup: int = 20) -> dict:
    dets, utime = streams(n, frames + warmup)
    control = BatchControl(ControlConfig.from_stack(cfg), np.arange(n), agent)
    depth = np.full(n, 10.0)
    q_time = [0.0]
    q_values = agent.q_values

    def timed_q(states):
        t0 = time.perf_counter()
        out = q_values(states)
        q_time[0] += time.perf_counter() - t0
        return out

    control.dqn.policy = type("Timed", (), {"q_values": staticmethod(timed_q)})()
    for k in range(warmup):
        control.step(dets[k], utime[k], depth)
    q_time[0] = 0.0
    t0 = time.perf_counter()
    for k in range(warmup, warmup + frames):
        control.step(dets[k], utime[k], depth)
    wall = time.perf_counter() - t0
    return {"n": n, "frames_per_env": frames, "env_frames_per_s": n * frames / wall, "step_ms": 1e3 * wall / frames,
            "q_forward_share": q_time[0] / wall, "fallback_share": control.tracker.fallback_envs / (n * (frames + warmup))}


def scalar_fps(cfg: StackConfig, agent, n: int, frames: int, warmup: int = 20) -> dict:
    dets, utime = streams(n, frames + warmup)
    env_streams = []
    for i in range(n):
        rows = [[r for r in dets[k, i].tolist() if not np.isnan(r[0])] for k in range(frames + warmup)]
        env_streams.append((rows, utime[:, i], np.full(frames + warmup, 10.0)))
    stacks = scalar_stacks(cfg, list(range(n)), env_streams, agent)

    def frame():
        for stack in stacks:
            tracks = stack.perceive()
            rate, _stats = stack.dqn.step(tracks)
            stack.actuate(tracks, rate)

    for _ in range(warmup):
        frame()
    t0 = time.perf_counter()
    for _ in range(frames):
        frame()
    wall = time.perf_counter() - t0
    return {"n": n, "frames_per_env": frames, "env_frames_per_s": n * frames / wall, "step_ms": 1e3 * wall / frames}


def main() -> int:
    parser = OneLineParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames (a smoke run)")
    ns = parser.parse_args()
    torch.set_num_threads(1)
    cfg = StackConfig(controller=ControllerConfig(training=False))
    c = cfg.controller
    agent = DoubleDqnAgent(c.history * 6, (c.n_yaw_levels, c.n_pitch_levels), cfg.dqn)
    scale = 0.2 if ns.quick else 1.0
    rows = {"scalar_cores": scalar_fps(cfg, agent, 8, int(500 * scale))}
    for n, frames in ((1, 2000), (256, 300), (1024, 120)):
        rows[f"batched_n{n}"] = batched_fps(cfg, agent, n, max(10, int(frames * scale)))
    print(f"{'':16s} {'envs':>6s} {'env frames/s':>14s} {'ms/step':>9s} {'Q share':>8s} {'fallback':>9s}")
    for name, r in rows.items():
        print(f"{name:16s} {r['n']:6d} {r['env_frames_per_s']:14,.0f} {r['step_ms']:9.3f} "
              f"{r.get('q_forward_share', float('nan')):8.2f} {r.get('fallback_share', float('nan')):9.3f}")
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
