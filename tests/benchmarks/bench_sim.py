"""Benchmark: the simulator core alone in lockstep (no bus), oracle and render modes, and memory.

    .venv/bin/python -m tests.benchmarks.bench_sim [--frames 3000]

Prints frames/s per mode beside the bare PyBullet cost of the same number of physics steps (the
baseline: stepSimulation on one body with no forces), and the resident memory. Targets: >= 2,000
frames/s oracle, >= 150 frames/s rendering 320x240, resident memory < 500 MB.
"""
from __future__ import annotations

import argparse
import json
import resource
import time

import pybullet

import aquatrack
from sim.core import SimConfig, SimCore, WorldParams


def run_core(mode: str, frames: int) -> float:
    core = SimCore(WorldParams(sim=SimConfig(mode=mode, scenario="random", seed=1)))
    cmd = aquatrack.robot_cmd_t()
    cmd.speed_m_s, cmd.yaw_rate_rad_s = 0.5, 0.1
    t0 = time.perf_counter()
    for k in range(frames):
        core.outputs()
        cmd.frame_seq = k
        core.apply_command(cmd)
        core.advance()
    fps = frames / (time.perf_counter() - t0)
    core.close()
    return fps


def bare_pybullet(steps: int) -> float:
    client = pybullet.connect(pybullet.DIRECT)
    box = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[0.3, 0.2, 0.06], physicsClientId=client)
    pybullet.createMultiBody(17.0, box, physicsClientId=client)
    t0 = time.perf_counter()
    for _ in range(steps):
        pybullet.stepSimulation(physicsClientId=client)
    rate = steps / (time.perf_counter() - t0)
    pybullet.disconnect(physicsClientId=client)
    return rate


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=3000)
    ns = parser.parse_args()
    substeps = 4
    oracle = run_core("oracle", ns.frames)
    render = run_core("render", max(300, ns.frames // 6))
    bare = bare_pybullet(ns.frames * substeps) / substeps
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"oracle lockstep  {oracle:8.0f} frames/s  (target >= 2000)")
    print(f"render lockstep  {render:8.0f} frames/s  (target >= 150, 320x240)")
    print(f"bare pybullet    {bare:8.0f} frames/s  ({substeps} stepSimulation per frame, no forces)")
    print(f"oracle / bare    {oracle / bare:8.2f}")
    print(f"max resident     {rss_mb:8.0f} MB     (target < 500)")
    print(json.dumps({"oracle_fps": oracle, "render_fps": render, "bare_pybullet_fps": bare, "max_rss_mb": rss_mb}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
