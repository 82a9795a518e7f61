"""Benchmark: the CNN detector per 320x240 frame on one core, beside the colour baseline in the same
run; and image-in to track-out latency through the detector service on the bus.

    deploy/isolated-bus.sh .venv/bin/python -m tests.benchmarks.bench_detector

Targets: CNN <= 8 ms per frame on one core; image-in to TRACKS-out median <= 15 ms.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import torch

import aquatrack
from research.detector.dataset import render_samples
from services.detector.backends import ColorDetector
from services.detector.cnn import CnnDetector
from services.runtime import channels as ch
from services.runtime.bus import Bus


def per_frame_ms(detector, frames) -> float:
    times = []
    for rgb in frames:
        t0 = time.perf_counter()
        detector.detect(rgb)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1000)


def bus_latency(frames, backend: str) -> dict:
    bus = Bus(None)
    sent, lat = {}, []
    bus.subscribe(ch.TRACKS, lambda m: lat.append(time.monotonic() - sent[m.frame_seq]) if m.frame_seq in sent else None)
    proc = subprocess.Popen([sys.executable, "-m", "services.detector", "--backend", backend, "--log-level", "WARNING"])
    seen = []
    bus.subscribe(ch.HEARTBEAT, lambda hb: seen.append(hb.service))
    while "detector" not in seen:
        bus.handle(0.1)
    for k, rgb in enumerate(frames * 3):
        msg = aquatrack.image_t()
        msg.utime, msg.frame_seq, msg.height, msg.width = k * 40_000, k, 240, 320
        msg.encoding, msg.data = aquatrack.image_t.ENCODING_RGB8, rgb.tobytes()
        msg.data_size = len(msg.data)
        sent[k] = time.monotonic()
        bus.publish(ch.CAMERA_IMAGE, msg)
        t_next = time.monotonic() + 0.04
        while time.monotonic() < t_next:
            bus.handle(max(0.0, t_next - time.monotonic()))
    proc.terminate()
    proc.wait()
    ms = np.array(lat) * 1000
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "frames": len(ms)}


def main() -> int:
    torch.set_num_threads(1)
    frames = [s.rgb for s in render_samples(100, 31337)]
    cnn = per_frame_ms(CnnDetector(threads=1), frames)
    color = per_frame_ms(ColorDetector(), frames)
    latency = bus_latency(frames[:50], "cnn")
    print(f"CNN detector:     {cnn:6.2f} ms per 320x240 frame, one core (target <= 8)")
    print(f"colour baseline:  {color:6.2f} ms per frame   CNN / colour {cnn / color:.1f}x")
    print(f"image in -> TRACKS out on the bus (CNN): median {latency['median_ms']:.1f} ms, p99 {latency['p99_ms']:.1f} ms"
          " (target median <= 15)")
    print(json.dumps({"cnn_ms": cnn, "color_ms": color, "bus_latency": latency}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
