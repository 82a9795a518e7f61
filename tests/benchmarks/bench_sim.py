"""Benchmark: the simulator core alone in lockstep (no bus), oracle and render modes, and memory.

    .venv/bin/python -m tests.benchmarks.bench_sim [--frames 3000]

Prints frames/s per mode and hydrodynamic model (coupled, the default, beside simple in the same run)
and the bare PyBullet cost of the same number of physics steps (the baseline: stepSimulation on one
body with no forces), and the resident memory. Targets (coupled): >= 2,000 frames/s oracle, >= 150
frames/s rendering 320x240, resident memory < 500 MB.
"""
from __future__ import annotations

import argparse
import json
import resource
import time

import pybullet

import aquatrack
from services.runtime.cli import OneLineParser
from sim.core import SimConfig, SimCore, WorldParams
from sim.params import HYDRO_MODELS, SwimmerParams


def run_core(mode: str, frames: int, hydro: str) -> float:
    core = SimCore(WorldParams(sim=SimConfig(mode=mode, scenario="random", seed=1), swimmer=SwimmerParams(hydro=hydro)))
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
    parser = OneLineParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--frames", type=int, default=3000)
    ns = parser.parse_args()
    substeps = 4
    out = {}
    for hydro in HYDRO_MODELS:
        out[f"oracle_fps_{hydro}"] = run_core("oracle", ns.frames, hydro)
        out[f"render_fps_{hydro}"] = run_core("render", max(300, ns.frames // 6), hydro)
    bare = bare_pybullet(ns.frames * substeps) / substeps
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for hydro in HYDRO_MODELS:
        target = "  (target >= 2000)" if hydro == "coupled" else ""
        print(f"oracle lockstep, {hydro:7s} {out[f'oracle_fps_{hydro}']:8.0f} frames/s{target}")
    for hydro in HYDRO_MODELS:
        target = "  (target >= 150, 320x240)" if hydro == "coupled" else ""
        print(f"render lockstep, {hydro:7s} {out[f'render_fps_{hydro}']:8.0f} frames/s{target}")
    print(f"coupled / simple, oracle  {out['oracle_fps_coupled'] / out['oracle_fps_simple']:8.2f}")
    print(f"bare pybullet             {bare:8.0f} frames/s  ({substeps} stepSimulation per frame, no forces)")
    print(f"max resident              {rss_mb:8.0f} MB     (target < 500)")
    print(json.dumps({**out, "bare_pybullet_fps": bare, "max_rss_mb": rss_mb}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
