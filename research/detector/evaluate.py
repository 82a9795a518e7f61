"""Evaluates a detector on frames freshly rendered by the simulator and prints JSON:

    python -m research.detector.evaluate --frames 300 --seed 777 [--backend cnn --weights W]

precision, recall (a detection is right when its IoU with the ground-truth box is >= 0.5), the mean IoU
and the mean confidence of the right ones, all in clear water; and the mean confidence of the diver's detection in the fog
region against the clear part of the same foggy image (the confidence must fall in fog). A missed
diver counts as confidence 0.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from research.detector.dataset import render_samples
from services.detector.backends import ColorDetector
from services.detector.cnn import DEFAULT_WEIGHTS, CnnDetector
from services.detector.sort import iou_matrix
from services.runtime.cli import OneLineParser, run_tool

IOU_MATCH = 0.5


def match_frame(dets: np.ndarray, box) -> tuple[int, int, int, list[float], float]:
    """(tp, fp, fn, ious of the true positives, confidence of the diver's detection or 0)."""
    if box is None:
        return 0, len(dets), 0, [], 0.0
    if len(dets) == 0:
        return 0, 0, 1, [], 0.0
    ious = iou_matrix(dets[:, :4], np.array([box]))[:, 0]
    best = int(np.argmax(ious))
    if ious[best] >= IOU_MATCH:
        return 1, len(dets) - 1, 0, [float(ious[best])], float(dets[best, 4])
    return 0, len(dets), 1, [], 0.0


def evaluate(detector, frames: int, seed: int) -> dict:
    tp = fp = fn = 0
    ious: list[float] = []
    confs: list[float] = []
    t_detect = 0.0
    for sample in render_samples(frames, seed, vary_water=False, fog="none", negatives=0.1, max_distance_m=10.0):
        t0 = time.perf_counter()
        dets = detector.detect(sample.rgb)
        t_detect += time.perf_counter() - t0
        a, b, c, i, conf = match_frame(dets, sample.box)
        tp, fp, fn = tp + a, fp + b, fn + c
        ious += i
        confs += [conf] * a
    conf = {}
    for side in ("left", "right"):  # fog in the left third; the diver either in it or in the right third
        values = []
        for sample in render_samples(max(20, frames // 3), seed + 1, vary_water=False, fog="left", bearing=side,
                                     negatives=0.0, max_distance_m=6.0):
            values.append(match_frame(detector.detect(sample.rgb), sample.box)[4] if sample.box is not None else 0.0)
        conf[side] = float(np.mean(values))
    return {"frames": frames, "seed": seed, "precision": tp / max(1, tp + fp), "recall": tp / max(1, tp + fn),
            "mean_iou": float(np.mean(ious)) if ious else 0.0,
            "mean_confidence_true_positives": float(np.mean(confs)) if confs else 0.0, "true_positives": tp,
            "false_positives": fp,
            "false_negatives": fn, "mean_confidence_clear": conf["right"], "mean_confidence_fog": conf["left"],
            "detect_ms_per_frame": 1000 * t_detect / frames}


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m research.detector.evaluate", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--frames", type=int, default=300, help="clear-water frames to render")
    parser.add_argument("--seed", type=int, default=777, help="render seed (pick one not used in training)")
    parser.add_argument("--backend", choices=("cnn", "color"), default="cnn")
    parser.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS)
    ns = parser.parse_args(argv)
    detector = CnnDetector(ns.weights) if ns.backend == "cnn" else ColorDetector()
    print(json.dumps({"backend": ns.backend, **evaluate(detector, ns.frames, ns.seed)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "evaluate"))
