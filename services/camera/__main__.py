"""Bus shell of the camera service: grabs frames at --rate-hz and publishes CAMERA_IMAGE.

A source that cannot be opened is a clear error at start; a failed grab is counted (dropped) and
retried; a video file ends the service at its end unless --loop.
"""
from __future__ import annotations

import argparse
import time

import cv2

from services.camera.core import CameraConfig, CameraCore
from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.errors import InputError
from services.runtime.service import ServiceRunner, bus_from_args, parse_config, run_service, service_parser

NAME = "camera"


def open_source(source: str) -> cv2.VideoCapture:
    cap = cv2.VideoCapture(int(source)) if source.isdigit() else cv2.VideoCapture(source)
    if not cap.isOpened():
        raise SystemExit(f"camera: cannot open source {source!r}")
    return cap


def build(bus: Bus, config: CameraConfig, cap: cv2.VideoCapture) -> ServiceRunner:
    core = CameraCore(config)
    runner = ServiceRunner(NAME, bus)
    is_file = not config.source.isdigit() and "://" not in config.source and "!" not in config.source

    def grab() -> None:
        ok, frame = cap.read()
        if not ok and is_file:
            if not config.loop:
                runner.stop()
                return
            cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = cap.read()
        try:
            bus.publish(ch.CAMERA_IMAGE, core.step(frame if ok else None, time.time_ns() // 1000))
        except InputError:
            bus.counters.dropped += 1

    runner.add_timer(1.0 / config.rate_hz, grab)
    return runner


def build_parser() -> argparse.ArgumentParser:
    """Every flag of the service: what its create() parses, and what the launcher checks its arguments
    against before it starts anything."""
    return service_parser(NAME, "Camera frames from OpenCV (device, GStreamer/RTSP URL, file) to CAMERA_IMAGE.",
                            CameraConfig)


def create(argv=None) -> ServiceRunner:
    parser = build_parser()
    ns, config = parse_config(parser, CameraConfig, argv)
    cap = open_source(config.source)
    runner = build(bus_from_args(ns), config, cap)
    runner.add_shutdown(cap.release)
    runner.apply_args(ns)
    return runner


if __name__ == "__main__":
    raise SystemExit(run_service(create))
