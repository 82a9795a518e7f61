"""Benchmark: one-way publish-to-handle latency between two processes, our runtime vs bare lcm.

    deploy/isolated-bus.sh .venv/bin/python -m tests.benchmarks.bench_bus_latency [--count 2000]

For a rate command and a 320x240 rgb8 image, a sender process publishes messages carrying their send
time (CLOCK_MONOTONIC, ns, in frame_seq) and a receiver process reports the latency at the moment its
handler has the decoded message. "bare" is lcm.LCM + lcm-gen decode; "runtime" is services.runtime's
Bus (typed decode, finite check, counters) inside a ServiceRunner loop. Prints a table and JSON with
median, p99 (median over rounds), lost (summed) and the runtime/bare ratio of the medians.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

import aquatrack
from services.runtime import channels as ch
from services.runtime.cli import OneLineParser

URL = "udpm://239.255.76.67:7690?ttl=0&recv_buf_size=8388608"


def make_msg(kind: str):
    if kind == "rate":
        msg = aquatrack.rate_cmd_t()
        msg.yaw_rate_rad_s, msg.valid = 0.1, True
        return ch.DQN_RATE, msg
    msg = aquatrack.image_t()
    msg.width, msg.height, msg.encoding = 320, 240, aquatrack.image_t.ENCODING_RGB8
    msg.data = bytes(320 * 240 * 3)
    msg.data_size = len(msg.data)
    return ch.CAMERA_IMAGE, msg


def receive(impl: str, kind: str, count: int, timeout_s: float) -> None:
    channel, _ = make_msg(kind)
    msg_type = ch.channel(channel).msg_type
    latencies_ns: list[int] = []
    if impl == "bare":
        import lcm

        lc = lcm.LCM(URL)

        def on_packet(_chan, data):
            msg = msg_type.decode(data)
            latencies_ns.append(time.monotonic_ns() - msg.frame_seq)

        lc.subscribe(channel, on_packet)
        print("ready", flush=True)
        deadline = time.monotonic() + timeout_s
        while len(latencies_ns) < count and time.monotonic() < deadline:
            lc.handle_timeout(50)
    else:
        from services.runtime.bus import Bus
        from services.runtime.service import ServiceRunner

        bus = Bus(URL)
        runner = ServiceRunner("bench", bus, heartbeat_period_s=1.0)

        def on_msg(msg):
            latencies_ns.append(time.monotonic_ns() - msg.frame_seq)
            if len(latencies_ns) >= count:
                runner.stop()

        bus.subscribe(channel, on_msg)
        print("ready", flush=True)
        runner.run(duration_s=timeout_s)
    print(json.dumps(latencies_ns), flush=True)


def send(impl: str, kind: str, count: int, rate_hz: float) -> None:
    channel, msg = make_msg(kind)
    if impl == "bare":
        import lcm

        lc = lcm.LCM(URL)

        def publish(m):
            lc.publish(channel, m.encode())
    else:
        from services.runtime.bus import Bus

        bus = Bus(URL)

        def publish(m):
            bus.publish(channel, m)
    period = 1.0 / rate_hz
    next_t = time.monotonic()
    for i in range(count):
        msg.utime = i
        msg.frame_seq = time.monotonic_ns()
        publish(msg)
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))


def run_pair(impl: str, kind: str, count: int, rate_hz: float) -> dict:
    receiver = subprocess.Popen([sys.executable, "-m", "tests.benchmarks.bench_bus_latency", "--role", "receive",
                                 "--impl", impl, "--kind", kind, "--count", str(count)],
                                stdout=subprocess.PIPE, text=True)
    assert receiver.stdout.readline().strip() == "ready"
    time.sleep(0.3)
    sender = subprocess.Popen([sys.executable, "-m", "tests.benchmarks.bench_bus_latency", "--role", "send",
                               "--impl", impl, "--kind", kind, "--count", str(count), "--rate-hz", str(rate_hz)])
    sender.wait()
    out, _ = receiver.communicate(timeout=60)
    lat_us = np.array(json.loads(out.strip().splitlines()[-1]), dtype=float) / 1000.0
    return {"impl": impl, "kind": kind, "sent": count, "lost": count - len(lat_us),
            "median_us": float(np.median(lat_us)), "p99_us": float(np.percentile(lat_us, 99))}


def main() -> int:
    parser = OneLineParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--role", choices=("main", "send", "receive"), default="main")
    parser.add_argument("--impl", choices=("bare", "runtime"), default="bare")
    parser.add_argument("--kind", choices=("rate", "image"), default="rate")
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--rate-hz", type=float, default=200.0)
    parser.add_argument("--rounds", type=int, default=5, help="alternating bare/runtime rounds per kind")
    ns = parser.parse_args()
    if ns.role == "receive":
        receive(ns.impl, ns.kind, ns.count, timeout_s=ns.count / 20 + 10)
        return 0
    if ns.role == "send":
        send(ns.impl, ns.kind, ns.count, ns.rate_hz)
        return 0
    results = []
    for kind, rate_hz in (("rate", 200.0), ("image", 50.0)):
        count = ns.count if kind == "rate" else max(100, ns.count // 4)
        # alternate bare and runtime over several rounds so drift in machine load hits both alike
        rounds = {"bare": [], "runtime": []}
        for _ in range(ns.rounds):
            for impl in ("bare", "runtime"):
                rounds[impl].append(run_pair(impl, kind, count, rate_hz))
        pair = {impl: {"impl": impl, "kind": kind, "rounds": len(rs), "sent": sum(r["sent"] for r in rs),
                       "lost": sum(r["lost"] for r in rs),
                       "median_us": float(np.median([r["median_us"] for r in rs])),
                       "p99_us": float(np.median([r["p99_us"] for r in rs]))}
                for impl, rs in rounds.items()}
        ratio = pair["runtime"]["median_us"] / pair["bare"]["median_us"]
        for impl in ("bare", "runtime"):
            r = pair[impl]
            print(f"{kind:6s} {impl:8s} median {r['median_us']:8.1f} us  p99 {r['p99_us']:8.1f} us  "
                  f"lost {r['lost']}/{r['sent']}")
        print(f"{kind:6s} overhead ratio (runtime/bare median) {ratio:.2f}x")
        results.append({"kind": kind, "bare": pair["bare"], "runtime": pair["runtime"], "ratio": ratio})
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
