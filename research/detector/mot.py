"""Runs the tracker over a MOTChallenge det.txt and prints MOTChallenge results to stdout:
``frame,id,x,y,w,h,1,-1,-1,-1`` with two decimals, as the published SORT writes them.

    python -m research.detector.mot ../shared/data/mot15-det/TUD-Campus.txt --classic
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from services.detector.sort import Sort, SortConfig, box_of
from services.runtime.cli import OneLineParser, run_tool

CLASSIC_DEFAULTS = {"max_age": 1, "min_hits": 3, "iou_threshold": 0.3}


def load_detections(path: Path) -> dict[int, np.ndarray]:
    """frame -> (N, 5) x1, y1, x2, y2, score."""
    data = np.loadtxt(path, delimiter=",", ndmin=2)
    out: dict[int, np.ndarray] = {}
    for frame in np.unique(data[:, 0]).astype(int):
        rows = data[data[:, 0] == frame]
        boxes = rows[:, 2:7].copy()
        boxes[:, 2:4] += boxes[:, 0:2]
        out[int(frame)] = boxes
    return out


def track_sequence(dets: dict[int, np.ndarray], config: SortConfig) -> list[str]:
    tracker = Sort(config)
    lines = []
    for frame in range(1, max(dets) + 1):
        for trk in tracker.update(dets.get(frame, np.empty((0, 5)))):
            x1, y1, x2, y2 = box_of(trk.x)
            lines.append(f"{frame},{trk.id},{x1:.2f},{y1:.2f},{x2 - x1:.2f},{y2 - y1:.2f},1,-1,-1,-1")
    return lines


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m research.detector.mot", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("det_txt", type=Path, help="MOTChallenge det.txt")
    parser.add_argument("--classic", action="store_true", help="classic SORT (7-D state, its defaults)")
    parser.add_argument("--max-age", type=int, default=None, help="frames a track survives unmatched")
    parser.add_argument("--min-hits", type=int, default=None, help="matches before a track is reported")
    parser.add_argument("--iou-threshold", type=float, default=None, help="smallest accepted IoU")
    ns = parser.parse_args(argv)
    defaults = CLASSIC_DEFAULTS if ns.classic else {f: getattr(SortConfig(), f) for f in CLASSIC_DEFAULTS}
    config = SortConfig(classic=ns.classic, **{k: getattr(ns, k) if getattr(ns, k) is not None else v
                                                for k, v in defaults.items()})
    sys.stdout.write("\n".join(track_sequence(load_detections(ns.det_txt), config)) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "mot"))
