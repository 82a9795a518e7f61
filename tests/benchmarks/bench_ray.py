"""Benchmark: the quick history table on the Ray backend (a local Ray of 2 CPUs) against the local
backend (2 workers), in the same run, fresh output folders each (no trial reused).

    deploy/isolated-bus.sh .venv/bin/python -m tests.benchmarks.bench_ray [--frames 300] [--trials 1]

Prints both wall times, the overhead of Ray as a share of the local wall time, and Ray's own start-up
(ray.init of a local instance until a first task has returned). Target: overhead <= 15%.
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from research.jobs import init_ray
from services.runtime.cli import OneLineParser

ROOT = Path(__file__).resolve().parents[2]


def table_wall_s(backend: str, trials: int, frames: int) -> float:
    out = Path(tempfile.mkdtemp())
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "research.studies.experiments", "table", "--engine", "bus", "--trials", str(trials),
                    "--frames", str(frames), "--workers", "2", "--backend", backend, "--out", str(out)],
                   check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def ray_start_s() -> float:
    t0 = time.perf_counter()
    ray = init_ray(None, 2)
    ray.get(ray.remote(lambda: 1).remote())
    wall = time.perf_counter() - t0
    ray.shutdown()
    return wall


def main() -> int:
    p = OneLineParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=1)
    p.add_argument("--frames", type=int, default=300)
    ns = p.parse_args()
    local = table_wall_s("local", ns.trials, ns.frames)
    on_ray = table_wall_s("ray", ns.trials, ns.frames)
    start = ray_start_s()
    print(f"table, {6 * ns.trials} trials x {ns.frames} frames: local (2 workers) {local:.1f} s, ray (2 CPUs) "
          f"{on_ray:.1f} s: overhead {100 * (on_ray - local) / local:+.0f}% (target <= 15%); "
          f"Ray start-up to a first task {start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
