"""Oracle detections: the ground-truth box through the CNN detector's measured error model, so control
trains without rendering.

The model comes from sim/perception_calibration.json, made by ``python -m research.detector.calibrate``
(the command is in the file): the CNN detector run on rendered frames at known distance, turbidity
and fog. Per frame, with the diver in view:
- missed or detected by a two-state Markov chain whose stationary miss probability is the measured
  miss rate at this distance, turbidity and fog (linear interpolation between the measured cells) and
  whose mean run of misses is the measured one (misses come in bursts, as a detector's do);
- a detected box's corners jitter with sigma = jitter_px + jitter_frac x (larger box side), the fit
  to the measured corner errors; its confidence is the measured mean confidence of the cell plus noise;
- false positives at the measured rate per frame, with low scores;
- everything is published latency_frames frames late: the detector's processing delay, rounded to the
  nearest whole frame (a lockstep run applies a frame's command before the next frame; a delay under
  half a frame is nearer 0 frames than 1). Default: the project's CNN, CNN_LATENCY_S, rounds to 0. The
  robot's YOLO on a Jetson-class board takes 23-34 ms per image (YOLOv5s, TensorRT: 33 ms on a TX2 at
  640 x 512, wang-xinyu/tensorrtx issue 693; 23-34 ms on a Xavier NX, issue 925), which rounds to 1
  frame: ``--latency-frames 1`` models it.
"""
from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from services.runtime import channels as ch
from services.runtime.config import param
from sim.camera import TargetView

CALIBRATION_FILE = Path(__file__).with_name("perception_calibration.json")
CALIBRATION = json.loads(CALIBRATION_FILE.read_text())
"""The measured detector error table (see the module docstring)."""
CNN_LATENCY_S = 0.0084
"""The CNN detector's processing time per 320 x 240 frame [s]: median of 100 calls of
services.detector.cnn.CnnDetector.detect (1 thread, default weights) on this project's 2-core build
machine, p95 14 ms (issue 22)."""


def latency_frames_for(latency_s: float, frame_rate_hz: float = ch.FRAME_RATE_HZ) -> int:
    """A processing delay in whole frames, rounded to the nearest [frames]."""
    return int(round(latency_s * frame_rate_hz))


@dataclass(frozen=True)
class OracleParams:
    jitter_px: float = param(CALIBRATION["box_noise"]["jitter_px"],
                             "corner jitter standard deviation, fixed part (measured) [px]")
    jitter_frac: float = param(CALIBRATION["box_noise"]["jitter_frac"],
                               "corner jitter standard deviation per pixel of box size (measured) [-]")
    false_positive_rate: float = param(CALIBRATION["box_noise"]["false_positives_per_frame"],
                                       "mean false positives per frame (measured) [1/frame]")
    mean_miss_run_frames: float = param(CALIBRATION["bursts"]["mean_miss_run_frames"],
                                        "mean length of a run of consecutive misses (measured) [frames]")
    miss_rate_scale: float = param(1.0, "multiplier on the measured miss rates (1: as measured) [-]")
    confidence_noise: float = param(0.04, "standard deviation of the confidence noise [-]")
    calibration_file: str = param("", "the measured miss and confidence table (research.detector.calibrate's format); "
                                      "empty: the committed sim/perception_calibration.json (study 3 gives its "
                                      "weakness's table, results/study3/)")
    latency_frames: int = param(latency_frames_for(CNN_LATENCY_S),
                                "frames between a frame and its detections: the detector's processing delay "
                                "rounded to whole frames; default the CNN's measured 8.4 ms -> 0 (a Jetson "
                                "YOLOv5s, 23-34 ms: 1) [frames]")


class MissTable:
    """Measured miss rate and mean confidence over (fog, turbidity, distance), linearly interpolated
    between the cells' centres (clamped at the ends). A table with ``abs_x_c_edges`` is also measured per
    band of the box centre's |x_c| (normalised to the half width; each cell names its band, ``abs_x_c``), and is
    interpolated between the bands' centres too: a weak half whose recall changes toward the centre line
    (results/study3/WEAKNESS.md, the centre bands)."""

    def __init__(self, table: dict):
        edges = table["distance_edges_m"]
        self.centres = [(a + b) / 2 for a, b in zip(edges[:-1], edges[1:])]
        self.turbidities = table["turbidities"]
        band_edges = table.get("abs_x_c_edges", [0.0, 1.0])
        self.band_centres = [(a + b) / 2 for a, b in zip(band_edges[:-1], band_edges[1:])]
        self.banded = len(self.band_centres) > 1
        """Whether lookups need the box centre's |x_c| (a table without bands ignores it)."""
        shape = (2, len(self.turbidities), len(self.band_centres), len(self.centres))
        self.miss = np.zeros(shape)
        self.conf = np.zeros(shape)
        self.conf[:] = np.nan
        for cell in table["cells"]:
            band = list(band_edges[:-1]).index(cell["abs_x_c"][0]) if "abs_x_c_edges" in table else 0
            i = (int(cell["fog"]), self.turbidities.index(cell["turbidity"]), band,
                 list(edges[:-1]).index(cell["distance_m"][0]))
            self.miss[i] = cell["miss_rate"]
            if cell["mean_confidence"] is not None:
                self.conf[i] = cell["mean_confidence"]
        # a cell where the diver was never detected has no confidence: take the nearest measured distance's
        for row in self.conf.reshape(-1, len(self.centres)):
            known = np.flatnonzero(~np.isnan(row))
            for k in np.flatnonzero(np.isnan(row)):
                row[k] = row[known[np.argmin(np.abs(known - k))]] if len(known) else 0.0

    def lookup(self, in_fog: bool, turbidity: float, distance_m: float, abs_x_c: float = 0.0) -> tuple[float, float]:
        miss, conf = self.lookup_many(np.array([bool(in_fog)]), turbidity, np.array([float(distance_m)]),
                                      np.array([float(abs_x_c)]))
        return float(miss[0]), float(conf[0])

    def lookup_many(self, in_fog: np.ndarray, turbidity: float, distance_m: np.ndarray,
                    abs_x_c: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Miss rate and mean confidence (N,) for N views (fog flags, distances and, for a banded table, the box
        centres' |x_c|), one turbidity: linear in the distance between the cells' centres, then in |x_c| between
        the bands' centres, then in the turbidity, clamped at the ends."""
        fog = np.asarray(in_fog, dtype=bool)
        out = []
        for grid in (self.miss, self.conf):
            rows = []
            for t in range(len(self.turbidities)):
                bands = np.array([np.where(fog, np.interp(distance_m, self.centres, grid[1, t, b]),
                                           np.interp(distance_m, self.centres, grid[0, t, b]))
                                  for b in range(len(self.band_centres))])
                rows.append(_interp_columns(abs_x_c, self.band_centres, bands) if self.banded else bands[0])
            out.append(_interp_rows(float(turbidity), self.turbidities, np.array(rows)))
        return out[0], out[1]


def _interp_columns(x: np.ndarray, xp, rows: np.ndarray) -> np.ndarray:
    """Column n of rows (len(xp), N) interpolated linearly at x[n] along xp (increasing), clamped at the ends."""
    j = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, len(xp) - 2)
    f = np.clip((np.asarray(x) - np.take(xp, j)) / (np.take(xp, j + 1) - np.take(xp, j)), 0.0, 1.0)
    n = np.arange(rows.shape[1])
    return rows[j, n] + f * (rows[j + 1, n] - rows[j, n])


def x_c_of(boxes: np.ndarray, width_px: int) -> np.ndarray:
    """x_c of the boxes' centres (N, 4: x1, y1, x2, y2), normalised to the half width (negative: left)."""
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
    return ((boxes[:, 0] + boxes[:, 2]) / 2 - width_px / 2) / (width_px / 2)


def _interp_rows(x: float, xp, rows: np.ndarray) -> np.ndarray:
    """rows (len(xp), N) interpolated linearly at x along xp (increasing), clamped at the ends: (N,)."""
    if x <= xp[0]:
        return rows[0]
    if x >= xp[-1]:
        return rows[-1]
    j = int(np.searchsorted(xp, x, side="right")) - 1
    f = (x - xp[j]) / (xp[j + 1] - xp[j])
    return rows[j] + f * (rows[j + 1] - rows[j])


def detect_one(p: OracleParams, rng: np.random.Generator, missing: bool, box, p_miss: float, confidence: float,
               width_px: int, height_px: int) -> tuple[list[tuple[float, float, float, float, float]], bool]:
    """One frame's detections of one detector before the latency, and its new miss state: the two-state
    miss chain (stationary miss share p_miss, mean miss run mean_miss_run_frames), the box's corner jitter,
    the confidence's noise, the false positives; box None when the diver is out of view (then p_miss is
    ignored). The draws from rng in this order: the chain, the jitter (4), the confidence, the false
    positives' count, then per false positive its size (2), position (2) and score. OracleDetector and
    OracleBatch call this."""
    out = []
    if box is not None:
        run = max(1.0, p.mean_miss_run_frames)
        # two-state chain with stationary miss share p_miss and mean miss run `run`
        stay_missed = 1.0 - 1.0 / run
        start_missing = 1.0 if p_miss >= 1.0 else min(1.0, p_miss / ((1.0 - p_miss) * run))
        missing = bool(rng.random() < (stay_missed if missing else start_missing))
        if not missing:
            x1, y1, x2, y2 = box
            sigma = p.jitter_px + p.jitter_frac * max(x2 - x1, y2 - y1)
            n1, n2, n3, n4 = rng.normal(0.0, sigma, 4).tolist()
            jx1, jy1, jx2, jy2 = x1 + n1, y1 + n2, x2 + n3, y2 + n4
            jx1, jx2 = sorted((min(width_px, max(0.0, jx1)), min(width_px, max(0.0, jx2))))
            jy1, jy2 = sorted((min(height_px, max(0.0, jy1)), min(height_px, max(0.0, jy2))))
            conf = min(1.0, max(0.05, confidence + rng.normal(0.0, p.confidence_noise)))
            if jx2 - jx1 >= 1 and jy2 - jy1 >= 1:
                out.append((float(jx1), float(jy1), float(jx2), float(jy2), conf))
    else:
        missing = False
    for _ in range(rng.poisson(p.false_positive_rate)):
        w, h = rng.uniform(8, 40, 2)
        x, y = rng.uniform(0, width_px - w), rng.uniform(0, height_px - h)
        out.append((float(x), float(y), float(x + w), float(y + h), float(rng.uniform(0.25, 0.45))))
    return out, missing


_TABLES: dict[str, MissTable] = {}


class CalibrationFileError(ValueError):
    """A calibration table that cannot be read (the message says why, in one line)."""


def table_for(params: OracleParams) -> MissTable:
    """The MissTable of ``params.calibration_file`` (empty: CALIBRATION), built once per process and path;
    CalibrationFileError (one line) for a missing or malformed file."""
    key = params.calibration_file
    if key not in _TABLES:
        if not key:
            _TABLES[key] = MissTable(CALIBRATION)
        else:
            try:
                _TABLES[key] = MissTable(json.loads(Path(key).read_text()))
            except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
                raise CalibrationFileError(f"{key}: not a readable calibration table ({type(exc).__name__}: {exc})") from None
    return _TABLES[key]


class OracleDetector:
    def __init__(self, params: OracleParams, width_px: int, height_px: int, seed: int, turbidity: float = 0.0,
                 table: MissTable | None = None):
        self.params = params
        self.width_px, self.height_px = width_px, height_px
        self.turbidity = turbidity
        self.rng = np.random.default_rng(seed)
        self.table = table_for(params) if table is None else table
        self.missing = False
        self.pending: deque = deque()

    def miss_probability(self, view: TargetView) -> float:
        """Stationary probability that the diver in this view goes undetected [0..1]."""
        if view.box is None:
            return 1.0
        p_miss, _ = self.table.lookup(view.in_fog, self.turbidity, view.distance_m, self._abs_x_c(view))
        return min(1.0, p_miss * self.params.miss_rate_scale)

    def _abs_x_c(self, view: TargetView) -> float:
        return abs(float(x_c_of(view.box, self.width_px)[0])) if self.table.banded and view.box is not None else 0.0

    def detect(self, view: TargetView) -> list[tuple[float, float, float, float, float]]:
        """Detections (x1, y1, x2, y2, confidence) published for this frame."""
        self.pending.append(self._detect_now(view))
        if len(self.pending) <= self.params.latency_frames:
            return []
        return self.pending.popleft()

    def _detect_now(self, view: TargetView) -> list[tuple[float, float, float, float, float]]:
        p_miss, conf = self.table.lookup(view.in_fog, self.turbidity, view.distance_m, self._abs_x_c(view))
        out, self.missing = detect_one(self.params, self.rng, self.missing, view.box,
                                       min(1.0, p_miss * self.params.miss_rate_scale), conf, self.width_px, self.height_px)
        return out


class OracleBatch:
    """N oracle detectors (OracleDetector's error model), one numpy Generator each: the table looked up for
    all N views at once (MissTable.lookup_many), then detect_one per detector, the draws as a lone
    OracleDetector of the same seed makes them."""

    def __init__(self, params: OracleParams, width_px: int, height_px: int, seeds, turbidity: float = 0.0,
                 table: MissTable | None = None):
        self.params = params
        self.width_px, self.height_px = width_px, height_px
        self.turbidity = turbidity
        self.table = table_for(params) if table is None else table
        self.rngs = [np.random.default_rng(int(s)) for s in np.atleast_1d(seeds)]
        self.missing = np.zeros(len(self.rngs), dtype=bool)
        self.pending: list[deque] = [deque() for _ in self.rngs]

    def reset_rows(self, rows, seeds) -> None:
        for i, s in zip(np.atleast_1d(rows), np.atleast_1d(seeds)):
            self.rngs[i] = np.random.default_rng(int(s))
            self.missing[i] = False
            self.pending[i] = deque()

    def detect(self, views) -> list[list[tuple[float, float, float, float, float]]]:
        """Per detector, the detections published for this frame, from sim.camera.TargetViews of N views."""
        p = self.params
        abs_x_c = np.where(views.has_box, np.abs(x_c_of(views.box, self.width_px)), 0.0) if self.table.banded else None
        miss, conf = self.table.lookup_many(views.in_fog, self.turbidity, views.distance_m, abs_x_c)
        p_miss = np.minimum(1.0, miss * p.miss_rate_scale).tolist()
        boxes, has_box, conf, missing = views.box.tolist(), views.has_box.tolist(), conf.tolist(), self.missing.tolist()
        out = []
        for i, rng in enumerate(self.rngs):
            dets, self.missing[i] = detect_one(p, rng, missing[i], tuple(boxes[i]) if has_box[i] else None, p_miss[i], conf[i],
                                               self.width_px, self.height_px)
            self.pending[i].append(dets)
            out.append([] if len(self.pending[i]) <= p.latency_frames else self.pending[i].popleft())
        return out
