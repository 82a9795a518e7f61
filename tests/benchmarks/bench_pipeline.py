"""Benchmark: the whole pipeline on the bus (every service its own process).

    deploy/isolated-bus.sh .venv/bin/python -m tests.benchmarks.bench_pipeline [--frames 3000]

1. lockstep, oracle detections, DQN learning online: frames/s from the first frame to the last (the
   stack's start, process starts and imports, left out as the in-process stack's construction is),
   beside the same cores in one process (research.harness.inprocess, no bus, one torch thread as the
   DQN service), --repeats pairs interleaved and the median ratio reported, and the bus stack with
   learning off, measured in the same run; and where the bus stack's CPU went (seconds per process
   per frame, cores busy on average);
2. lockstep, rendering 320x240 and the CNN detector: frames/s;
   the same with the command channels authenticated (--bus-auth, HMAC-SHA256), and the cost of one
   tag (sign or verify) beside encoding the message;
3. realtime: latency from the simulator publishing a frame's detections or image to the robot command
   of that frame arriving (median, p99), measured by a listener on the bus;
4. resident memory of the whole stack (sum over the services' processes, from their heartbeat pids).
Targets: >= 300 frames/s; >= 40 frames/s with rendering and CNN; latency median <= 15 ms, p99 <= 40 ms;
memory < 2 GB.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from research.harness.inprocess import InProcessStack, StackConfig
from services.mux.core import MuxConfig
from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.cli import OneLineParser


def launcher(frames: int, *extra: str) -> dict:
    out = Path(tempfile.mkdtemp()) / "run"
    subprocess.run([sys.executable, "-m", "services.launcher", "--quiet", "--no-record", "--on-lost", "reset",
                    "--frames", str(frames), "--report-dir", str(out), *extra], check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / "summary.json").read_text())


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def realtime_latency(seconds: float, backend: str) -> dict:
    bus = Bus(None)
    sent, latencies, pids, memory = {}, [], {}, []
    frame_channel = ch.ORACLE_DETECTIONS if backend == "oracle" else ch.CAMERA_IMAGE
    bus.subscribe(frame_channel, lambda m: sent.setdefault(m.frame_seq, time.monotonic()))
    bus.subscribe(ch.ROBOT_CMD, lambda m: latencies.append(time.monotonic() - sent[m.frame_seq])
                  if m.frame_seq in sent else None)
    bus.subscribe(ch.HEARTBEAT, lambda hb: pids.__setitem__(hb.service, hb.pid))
    proc = subprocess.Popen([sys.executable, "-m", "services.launcher", "--quiet", "--no-record", "--clock", "realtime",
                             "--frames", str(int(seconds * 25)), "--backend", backend,
                             "--report-dir", tempfile.mkdtemp()], stdout=subprocess.DEVNULL)
    last_mem = 0.0
    while proc.poll() is None:
        bus.handle(0.01)
        if time.monotonic() - last_mem > 1.0 and len(pids) >= 6:
            memory.append(sum(rss_mb(pid) for pid in pids.values()))
            last_mem = time.monotonic()
    lat_ms = np.array(latencies[25:]) * 1000  # skip the start-up second
    return {"median_ms": float(np.median(lat_ms)), "p99_ms": float(np.percentile(lat_ms, 99)), "samples": len(lat_ms),
            "stack_rss_mb": max(memory) if memory else float("nan")}


def hmac_cost_us(n: int = 20000) -> tuple[float, float]:
    """Median cost of one auth tag (the bus signs on publish and verifies on receipt the same way) and of
    encoding the same message."""
    import aquatrack
    from services.runtime.bus import auth_tag

    key, msg = bytes(32), aquatrack.robot_cmd_t()
    costs = []
    for fn in (lambda: auth_tag(key, msg), msg.encode):
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        costs.append(float(np.median(times) * 1e6))
    return costs[0], costs[1]


def in_process_fps(frames: int) -> float:
    """The same cores in one process (no bus), shared control with learning, from the first frame; one
    torch thread, as the DQN service runs by default (--threads 1)."""
    import torch

    torch.set_num_threads(1)
    stack = InProcessStack(StackConfig(mux=MuxConfig(mode="shared")))
    t0 = time.perf_counter()
    for _ in range(frames):
        stack.step()
    fps = frames / (time.perf_counter() - t0)
    stack.close()
    return fps


def main() -> int:
    parser = OneLineParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3,
                        help="bus and in-process runs, interleaved: this machine's speed drifts by tens of percent "
                             "within minutes, so the ratio is taken pair by pair and its median reported")
    ns = parser.parse_args()
    pairs = []
    for _ in range(ns.repeats):
        bus_run = launcher(ns.frames, "--mode", "shared", "--training", "true")
        pairs.append((bus_run, in_process_fps(ns.frames)))
    ratios = [b["frames_per_s_running"] / f for b, f in pairs]
    bus_oracle, inproc = pairs[int(np.argsort(ratios)[len(ratios) // 2])]  # the median pair
    bus_no_learning = launcher(ns.frames, "--mode", "shared", "--training", "false")
    bus_auth = launcher(ns.frames, "--mode", "shared", "--training", "true", "--bus-auth")
    tag_us, encode_us = hmac_cost_us()
    render = launcher(max(300, ns.frames // 6), "--mode", "shared", "--backend", "cnn")
    latency = realtime_latency(20.0, "oracle")
    latency_cnn = realtime_latency(20.0, "cnn")
    bus_fps = bus_oracle["frames_per_s_running"]
    print(f"lockstep oracle + online learning, bus:  {bus_fps:6.0f} frames/s (target >= 300; "
          f"{bus_oracle['frames_per_s']:.0f} with the stack's start)")
    print(f"same cores in one process (baseline):    {inproc:6.0f} frames/s   bus/in-process {bus_fps / inproc:.2f}"
          f" (target >= 0.8; the median of {ns.repeats} interleaved pairs)")
    print("  pairs (bus, in-process frames/s, ratio): " + "; ".join(
        f"{b['frames_per_s_running']:.0f}, {f:.0f}, {r:.2f}" for (b, f), r in zip(pairs, ratios)))
    cpu = bus_oracle["cpu"]
    per_frame = {k: 1e3 * v / ns.frames for k, v in sorted(cpu["cpu_s"].items(), key=lambda kv: -kv[1])}
    print(f"  bus CPU per frame: {sum(per_frame.values()):.2f} ms in all (in one process: {1e3 / inproc:.2f} ms); "
          f"{cpu['cores_busy']:.2f} of {cpu['cores']} cores busy; "
          + ", ".join(f"{k} {v:.2f}" for k, v in per_frame.items()))
    busiest = max(cpu["cpu_s"], key=cpu["cpu_s"].get)
    print(f"  busiest process: {busiest}, {cpu['cpu_s'][busiest] / cpu['wall_s']:.2f} of a core from the first frame "
          f"to the end (a process at 1.00 sets the rate: in lockstep each frame waits for it)")
    print(f"bus, learning off (the chain alone):     {bus_no_learning['frames_per_s_running']:6.0f} frames/s")
    print(f"bus + online learning, --bus-auth:       {bus_auth['frames_per_s_running']:6.0f} frames/s   "
          f"auth/plain {bus_auth['frames_per_s_running'] / bus_fps:.2f}")
    print(f"HMAC-SHA256 tag of one ROBOT_CMD:        {tag_us:6.1f} us   (encoding it: {encode_us:.1f} us)")
    print(f"lockstep render 320x240 + CNN, bus:      {render['frames_per_s_running']:6.0f} frames/s (target >= 40)")
    print(f"realtime frame -> ROBOT_CMD (oracle):    median {latency['median_ms']:.1f} ms  p99 {latency['p99_ms']:.1f} ms")
    print(f"realtime frame -> ROBOT_CMD (CNN):       median {latency_cnn['median_ms']:.1f} ms  p99 {latency_cnn['p99_ms']:.1f} ms"
          "  (target median <= 15, p99 <= 40)")
    print(f"stack resident memory (CNN run):         {latency_cnn['stack_rss_mb']:.0f} MB (target < 2048)")
    print(json.dumps({"bus_oracle_fps": bus_fps, "inprocess_fps": inproc, "bus_cpu": cpu,
                      "pairs": [[b["frames_per_s_running"], f] for b, f in pairs],
                      "bus_no_learning_fps": bus_no_learning["frames_per_s_running"],
                      "bus_auth_fps": bus_auth["frames_per_s_running"], "hmac_tag_us": tag_us, "encode_us": encode_us,
                      "render_cnn_fps": render["frames_per_s_running"], "latency_oracle": latency, "latency_cnn": latency_cnn}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
