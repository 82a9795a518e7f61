"""Benchmark: what ROS 2 and Foxglove cost the running stack (issue 42).

    deploy/isolated-bus.sh .venv/bin/python -m tests.benchmarks.bench_ros2 [--frames 1500] [--seconds 10]

1. The bridge: the robot stack's dry run on a recorded run (the oracle's detections, as fast as the stack
   answers) without and with --ros2-bridge, a Cyclone DDS reader taking every /cmd_vel, /tracks and /odom
   message as a ROS 2 node would; per run the frame -> ROBOT_CMD latency (median, p99) and the CPU seconds per
   frame of the stack's services and of the bridge, measured in the same benchmark run.
2. Foxglove live: services.tools.foxglove_live beside a bus carrying TRACKS, ROBOT_STATE and 320 x 240 JPEG
   frames at 25 Hz: its CPU share with no client, then with one client subscribed to every topic.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from services.launcher.supervisor import cpu_seconds
from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.cli import OneLineParser
from tests.helpers import valid_message

ROOT = Path(__file__).resolve().parents[2]


def record(frames: int, out: Path) -> Path:
    subprocess.run([sys.executable, "-m", "services.launcher", "--frames", str(frames), "--mode", "pid_only", "--quiet",
                    "--report-dir", str(out)], cwd=ROOT, check=True, capture_output=True)
    return out / "run.lcmlog"


def dds_reader(stop: threading.Event, counts: dict) -> None:
    from cyclonedds.core import Policy, Qos
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    from services.ros2.dds import dds_type, wire_topic
    from services.ros2.mapping import TOPICS

    dp = DomainParticipant(0)
    qos = Qos(Policy.Reliability.Reliable(max_blocking_time=100_000_000), Policy.History.KeepLast(10))
    readers = {t: DataReader(dp, Topic(dp, wire_topic(t), dds_type(TOPICS[t].msgtype)), qos=qos)
               for t in ("/cmd_vel", "/tracks", "/odom")}
    while not stop.is_set():
        for t, r in readers.items():
            counts[t] = counts.get(t, 0) + len(r.take(N=100))
        time.sleep(0.01)


def dry_run(log: Path, out: Path, bridge: bool) -> dict:
    cmd = [str(ROOT / "deploy" / "start-robot.sh"), "--dry-run", str(log), "--replay-speed", "0", "--no-record",
           "--quiet", "--report-dir", str(out), *(["--ros2-bridge"] if bridge else [])]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    return json.loads((out / "summary.json").read_text())


def bridge_rows(frames: int, tmp: Path) -> list[str]:
    os.environ.setdefault("CYCLONEDDS_URI", (ROOT / "deploy" / "cyclonedds.xml").as_uri())
    log = record(frames, tmp / "recorded")
    rows = []
    for bridge in (False, True):
        stop, counts = threading.Event(), {}
        reader = threading.Thread(target=dds_reader, args=(stop, counts), daemon=True)
        reader.start()
        s = dry_run(log, tmp / f"dry-{bridge}", bridge)
        time.sleep(0.5)
        stop.set()
        reader.join(5)
        d, cpu = s["dry_run"], s["cpu"]["cpu_s"]
        n = d["frames_seen"]
        stack = sum(v for k, v in cpu.items() if k not in ("bridge", "lcm-logger", "launcher"))
        rows.append(f"| {'with' if bridge else 'without'} the bridge | {n} | {d['frame_to_cmd_latency_ms_median']:.2f} | "
                    f"{d['frame_to_cmd_latency_ms_p99']:.2f} | {1000 * stack / n:.2f} | "
                    f"{1000 * cpu.get('bridge', 0.0) / n:.2f} | {counts if bridge else '-'} |")
    return ["| dry run | frames | latency median [ms] | p99 [ms] | stack CPU [ms/frame] | bridge CPU [ms/frame] | "
            "DDS messages taken |", "|---|---|---|---|---|---|---|", *rows]


def publish(url: str, stop: threading.Event) -> None:
    bus = Bus(url)
    seq = 0
    while not stop.is_set():
        seq += 1
        for channel in (ch.TRACKS, ch.ROBOT_STATE, ch.CAMERA_IMAGE):
            bus.publish(channel, valid_message(channel, seq))
        time.sleep(0.04)


def foxglove_rows(seconds: float) -> list[str]:
    from websockets.sync.client import connect

    url = os.environ.get("LCM_DEFAULT_URL")
    server = subprocess.Popen([sys.executable, "-m", "services.tools.foxglove_live", "--port", "8791"], cwd=ROOT,
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    server.stdout.readline()  # listening
    stop = threading.Event()
    sender = threading.Thread(target=publish, args=(url, stop), daemon=True)
    sender.start()
    rows = []
    try:
        time.sleep(1.0)
        c0 = cpu_seconds(server.pid)
        time.sleep(seconds)
        idle = (cpu_seconds(server.pid) - c0) / seconds
        with connect("ws://127.0.0.1:8791", subprotocols=["foxglove.sdk.v1"]) as ws:
            channels = []
            json.loads(ws.recv(timeout=5))
            while len(channels) < len(ch.CHANNELS):
                channels += json.loads(ws.recv(timeout=5)).get("channels", [])
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c["id"], "channelId": c["id"]}
                                                                      for c in channels]}))
            received, c0, t0 = 0, cpu_seconds(server.pid), time.monotonic()
            while time.monotonic() - t0 < seconds:
                try:
                    received += isinstance(ws.recv(timeout=0.5), bytes)
                except TimeoutError:
                    pass
            one = (cpu_seconds(server.pid) - c0) / seconds
        rows = ["| foxglove_live | CPU [% of one core] | messages to the client per s |", "|---|---|---|",
                f"| no client (25 Hz of TRACKS, ROBOT_STATE, 320 x 240 JPEG) | {100 * idle:.1f} | 0 |",
                f"| one client, every topic | {100 * one:.1f} | {received / seconds:.0f} |"]
    finally:
        stop.set()
        server.terminate()
        server.wait(10)
    return rows


def main() -> int:
    p = OneLineParser(prog="python -m tests.benchmarks.bench_ros2", description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=1500)
    p.add_argument("--seconds", type=float, default=10.0)
    ns = p.parse_args()
    if not os.environ.get("AQUATRACK_ISOLATED"):
        print("bench_ros2: run inside deploy/isolated-bus.sh", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        print("\n".join(bridge_rows(ns.frames, Path(tmp))))
    print()
    print("\n".join(foxglove_rows(ns.seconds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
