"""Benchmark: memory over a long lockstep run (the paper's 45,000-frame trial), per process.

    deploy/isolated-bus.sh .venv/bin/python -m tests.benchmarks.bench_soak [--frames 45000]

Runs the whole stack (shared control, the DQN learning online, recording on) and samples every
service's resident memory (from the pids in their heartbeats) and the launcher's every 10 s; prints per
process the first and last sample after the first minute, the largest, and the growth per 10,000
frames (least squares). Target: flat (growth well under 1 MB per 10,000 frames) for every process.
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time

import numpy as np

from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.cli import OneLineParser
from tests.benchmarks.bench_pipeline import rss_mb


def main() -> int:
    p = OneLineParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=45000)
    p.add_argument("--every-s", type=float, default=10.0)
    ns = p.parse_args()
    bus = Bus(None)
    pids, frame = {}, [0]
    bus.subscribe(ch.HEARTBEAT, lambda hb: pids.__setitem__(hb.service, hb.pid))
    bus.subscribe(ch.SIM_TICK, lambda m: frame.__setitem__(0, m.frame_seq))
    proc = subprocess.Popen([sys.executable, "-m", "services.launcher", "--quiet", "--mode", "shared", "--frames",
                             str(ns.frames), "--on-lost", "reset", "--report-dir", tempfile.mkdtemp()],
                            stdout=subprocess.DEVNULL)
    samples: dict[str, list[tuple[int, float]]] = {}
    last = time.monotonic()
    t0 = last
    while proc.poll() is None:
        bus.handle(0.05)
        if time.monotonic() - last >= ns.every_s and len(pids) >= 6:
            last = time.monotonic()
            for name, pid in {**pids, "launcher": proc.pid}.items():
                mb = rss_mb(pid)
                if mb > 0:
                    samples.setdefault(name, []).append((frame[0], mb))
    wall = time.monotonic() - t0
    print(f"{ns.frames} frames in {wall:.0f} s; resident memory per process [MB]:")
    print(f"{'process':10s} {'at 1 min':>9s} {'last':>9s} {'max':>9s} {'MB per 10k frames':>18s}")
    for name, rows in sorted(samples.items()):
        rows = [r for r in rows if r[0] >= 1500] or rows  # after the first minute (start-up, imports)
        frames = np.array([r[0] for r in rows], float)
        mb = np.array([r[1] for r in rows])
        slope = float(np.polyfit(frames, mb, 1)[0] * 10_000) if len(rows) >= 3 else float("nan")
        print(f"{name:10s} {mb[0]:9.1f} {mb[-1]:9.1f} {mb.max():9.1f} {slope:18.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
