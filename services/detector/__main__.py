"""Bus shell of the detector + SORT service.

oracle backend: ORACLE_DETECTIONS in (the simulator's noisy ground truth), tracking only.
color / cnn / yolo: CAMERA_IMAGE in, the backend detects. Publishes DETECTIONS and TRACKS per frame.
"""
from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

from services.detector import DEFAULT_WEIGHTS
from services.detector.backends import CnnConfig, ColorConfig, ColorDetector, OnnxYoloDetector, YoloConfig
from services.detector.core import DetectorConfig, DetectorCore
from services.detector.sort import SortConfig
from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.freshness import FrameOrder
from services.runtime.service import ServiceRunner, bus_from_args, parse_config, run_service, service_parser

NAME = "detector"
log = logging.getLogger("aquatrack.detector")


def make_detector(config: DetectorConfig, color: ColorConfig, cnn: CnnConfig, yolo: YoloConfig, weights: Path):
    if config.backend == "color":
        return ColorDetector(color)
    if config.backend == "cnn":
        from services.detector.cnn import CnnDetector  # torch: only in a detector that runs the CNN

        return CnnDetector(weights, cnn)
    if config.backend == "yolo":
        return OnnxYoloDetector(yolo)
    return None


def build(bus: Bus, core: DetectorCore, max_frame_lag_s: float = 0.0) -> ServiceRunner:
    runner = ServiceRunner(NAME, bus)
    order = FrameOrder(max_frame_lag_s)
    step = core.step_detections if core.config.backend == "oracle" else core.step_image

    def on_frame(msg) -> None:
        order.check(msg.frame_seq, msg.utime, time.monotonic())  # old, repeated, forged or stale: dropped
        skipped_before = core.skipped_boxes
        det_msg, tracks_msg = step(msg)
        bus.publish(ch.TRACKS, tracks_msg)  # first: the controllers wait on it, DETECTIONS is for the record
        bus.publish(ch.DETECTIONS, det_msg)
        bus.counters.dropped += core.skipped_boxes - skipped_before  # bad boxes inside a good message

    bus.subscribe(ch.ORACLE_DETECTIONS if core.config.backend == "oracle" else ch.CAMERA_IMAGE, on_frame)
    return runner


def build_parser() -> argparse.ArgumentParser:
    """Every flag of the service: what its create() parses, and what the launcher checks its arguments
    against before it starts anything."""
    parser = service_parser(NAME, "Detector (oracle, colour, CNN or ONNX YOLO) + SORT to one target box.",
                            (DetectorConfig, SortConfig, ColorConfig, CnnConfig, YoloConfig))
    parser.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS, help="CNN weights (cnn backend)")
    parser.add_argument("--max-frame-lag-s", type=float, default=0.0,
                        help="drop frames arriving later than this beyond the quickest (realtime); 0: order only [s]")
    return parser


def create(argv=None) -> ServiceRunner:
    parser = build_parser()
    ns, (config, sort, color, cnn, yolo) = parse_config(parser, (DetectorConfig, SortConfig, ColorConfig, CnnConfig,
                                                                  YoloConfig), argv)
    core = DetectorCore(config, sort, make_detector(config, color, cnn, yolo, ns.weights))  # bad weights: clear error here
    runner = build(bus_from_args(ns), core, ns.max_frame_lag_s)
    runner.apply_args(ns)
    return runner


if __name__ == "__main__":
    raise SystemExit(run_service(create))
