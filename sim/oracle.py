"""Oracle detections: the ground-truth box through a noise model, so control trains without rendering.

Per frame: the true box is detected with a probability that falls with distance, toward the image
border and in fog; its corners jitter by a few pixels (more for bigger boxes); its confidence follows
the same visibility terms plus noise; false positives appear at a small Poisson rate with low scores.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.runtime.config import param
from sim.camera import TargetView


@dataclass(frozen=True)
class OracleParams:
    jitter_px: float = param(1.0, "corner jitter standard deviation, fixed part [px]")
    jitter_frac: float = param(0.02, "corner jitter standard deviation per pixel of box size [-]")
    confidence_noise: float = param(0.04, "standard deviation of the confidence noise [-]")
    range_m: float = param(12.0, "distance scale of the confidence fall-off exp(-d / range) [m]")
    border_penalty: float = param(0.35, "confidence lost at the image border (quartic in the centre offset) [-]")
    min_area_px: float = param(60.0, "boxes much smaller than this are hard: confidence *= 1 - exp(-a / this) [px^2]")
    detect_threshold: float = param(0.25, "a detection is reported only above this confidence [-]")
    false_positive_rate: float = param(0.02, "mean false positives per frame [1/frame]")


class OracleDetector:
    def __init__(self, params: OracleParams, width_px: int, height_px: int, seed: int):
        self.params = params
        self.width_px, self.height_px = width_px, height_px
        self.rng = np.random.default_rng(seed)

    def true_confidence(self, view: TargetView) -> float:
        """The confidence a good detector would have for this view, before noise [0..1]."""
        p = self.params
        if view.box is None:
            return 0.0
        x1, y1, x2, y2 = view.box
        xc = (x1 + x2 - self.width_px) / self.width_px
        yc = (y1 + y2 - self.height_px) / self.height_px
        area = (x2 - x1) * (y2 - y1)
        conf = math.sqrt(view.visibility) * math.exp(-view.distance_m / p.range_m)
        conf *= 1.0 - p.border_penalty * max(abs(xc), abs(yc)) ** 4
        conf *= 1.0 - math.exp(-area / p.min_area_px)
        return min(1.0, max(0.0, conf * 1.15))

    def detect(self, view: TargetView) -> list[tuple[float, float, float, float, float]]:
        """Detections (x1, y1, x2, y2, confidence) for one frame."""
        p, rng = self.params, self.rng
        out = []
        if view.box is not None:
            conf = self.true_confidence(view) + rng.normal(0.0, p.confidence_noise)
            if conf >= p.detect_threshold:
                x1, y1, x2, y2 = view.box
                sigma = p.jitter_px + p.jitter_frac * max(x2 - x1, y2 - y1)
                jx1, jy1, jx2, jy2 = np.array(view.box) + rng.normal(0.0, sigma, 4)
                jx1, jx2 = sorted((min(self.width_px, max(0.0, jx1)), min(self.width_px, max(0.0, jx2))))
                jy1, jy2 = sorted((min(self.height_px, max(0.0, jy1)), min(self.height_px, max(0.0, jy2))))
                if jx2 - jx1 >= 1 and jy2 - jy1 >= 1:
                    out.append((float(jx1), float(jy1), float(jx2), float(jy2), float(min(1.0, conf))))
        for _ in range(rng.poisson(p.false_positive_rate)):
            w, h = rng.uniform(8, 40, 2)
            x, y = rng.uniform(0, self.width_px - w), rng.uniform(0, self.height_px - h)
            out.append((float(x), float(y), float(x + w), float(y + h), float(rng.uniform(0.25, 0.45))))
        return out
