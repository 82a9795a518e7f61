"""SORT (Bewley et al., "Simple Online and Realtime Tracking", ICIP 2016): a constant-velocity Kalman
filter per box, IoU association by the Hungarian method, births and deaths by hit counts and age.

Two layouts: ``classic`` behaves rule by rule as the published implementation (abewley/sort; checked
against its output on the 11 MOT15 sequences), ``paper`` filters the detection confidence too and
reports the target through short detection gaps, as the controllers need. Every rule, the association
and why the filter runs as independent 2-state blocks: services/detector/README.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from services.runtime.config import param
from services.runtime.elementwise import where


@dataclass(frozen=True)
class SortConfig:
    classic: bool = param(False, "classic SORT: 7-D state, report rule and defaults of the SORT paper")
    max_age: int = param(25, "frames a track survives without a match [frames] (classic SORT: 1)")
    min_hits: int = param(3, "matches before a track is reported [count]")
    iou_threshold: float = param(0.3, "smallest IoU of an accepted match [-]")


class BoxModel:
    """Matrices of one state layout (F, H, Q, R, initial P; the filterpy form) and their diagonals."""

    def __init__(self, classic: bool):
        self.classic = classic
        n_meas = 4 if classic else 5
        n_rate = 3 if classic else 5   # classic SORT has no rate for the aspect ratio
        self.dim_z, self.dim_x, self.n_rate = n_meas, n_meas + n_rate, n_rate
        self.F = np.eye(self.dim_x)
        for i in range(n_rate):
            self.F[i, n_meas + i] = 1.0
        self.H = np.eye(self.dim_z, self.dim_x)
        if classic:
            # the SORT paper's noise set-up: uncertain initial velocities, small process noise on rates
            self.R = np.diag([1.0, 1.0, 10.0, 10.0])
            self.P0 = np.diag([10.0, 10.0, 10.0, 10.0, 1e4, 1e4, 1e4])
            self.Q = np.diag([1.0, 1.0, 1.0, 1.0, 0.01, 0.01, 1e-4])
        else:
            # pixels, px^2, ratio and score: measurement noise of a good detector on 320x240 frames
            self.R = np.diag([2.0, 2.0, 50.0, 0.01, 0.01])
            self.P0 = np.diag([10.0, 10.0, 100.0, 0.1, 0.05, 1e3, 1e3, 1e4, 0.01, 0.01])
            self.Q = np.diag([1.0, 1.0, 10.0, 1e-3, 1e-3, 0.5, 0.5, 5.0, 1e-4, 1e-3])
        d = lambda m: [float(v) for v in np.diag(m)]  # noqa: E731
        self.q_pos, self.q_vel = d(self.Q)[:n_meas], d(self.Q)[n_meas:]
        self.p0_pos, self.p0_vel = d(self.P0)[:n_meas], d(self.P0)[n_meas:]
        self.r = d(self.R)
        # hits a track is born with: the published SORT does not count the first detection; the
        # paper mode does (see the module docstring)
        self.born_hits = 0 if classic else 1


def area_rate(area, rate):
    """The area's rate for the next predict: 0 where it would predict a non-positive area (floats or arrays)."""
    return where(area + rate <= 0, 0.0, rate)


def predict_block(x, v, p00, p01, p11, q_pos, q_vel):
    """One quantity's constant-velocity predict, x += v and P = F P F' + Q on its 2x2 block [p00 p01; p01 p11];
    returns (x, p00, p01, p11). Floats or arrays: the tracker service and the batched engine both step it."""
    return x + v, p00 + (2.0 * p01 + p11 + q_pos), p01 + p11, p11 + q_vel


def update_block(x, v, p00, p01, p11, z, r):
    """One quantity's measurement update with noise ``r``: the Kalman gains k0 (quantity) and k1 (its rate),
    and the Joseph form (I - K H) P (I - K H)' + K R K' on the block; returns (x, v, p00, p01, p11). Floats or
    arrays (``** 2`` is libm's pow on a float and a square on an array: 1 ulp apart on ~0.1% of values)."""
    s = p00 + r                          # H P H' + R
    k0 = p00 / s
    k1 = p01 / s
    resid = z - x
    return (x + k0 * resid, v + k1 * resid, (1 - k0) ** 2 * p00 + r * k0 * k0,
            (1 - k0) * (p01 - k1 * p00) + r * k0 * k1, k1 * k1 * p00 - 2 * k1 * p01 + p11 + r * k1 * k1)


class KalmanTrack:
    """One track: per measured quantity i a position x_i, a rate v_i (i < n_rate) and the covariance
    block [p00_i, p01_i, p11_i]."""
    __slots__ = ("id", "x", "v", "p00", "p01", "p11", "age", "hits", "hit_streak", "time_since_update", "score")

    def __init__(self, track_id: int, z: list[float], model: BoxModel, score: float):
        self.id = track_id
        self.x = list(z)
        self.v = [0.0] * model.n_rate
        self.p00 = list(model.p0_pos)
        self.p01 = [0.0] * model.n_rate
        self.p11 = list(model.p0_vel)
        self.age, self.time_since_update, self.score = 0, 0, score
        self.hits = self.hit_streak = model.born_hits

    def predict(self, m: BoxModel) -> None:
        x, v, p00, p01, p11 = self.x, self.v, self.p00, self.p01, self.p11
        v[2] = area_rate(x[2], v[2])
        for i in range(m.n_rate):
            x[i], p00[i], p01[i], p11[i] = predict_block(x[i], v[i], p00[i], p01[i], p11[i], m.q_pos[i], m.q_vel[i])
        for i in range(m.n_rate, m.dim_z):  # a quantity without rate: P += Q
            p00[i] += m.q_pos[i]
        self.age += 1
        if self.time_since_update > 0:
            self.hit_streak = 0
        self.time_since_update += 1

    def update(self, z: list[float], m: BoxModel, score: float) -> None:
        x, v, p00, p01, p11 = self.x, self.v, self.p00, self.p01, self.p11
        for i in range(m.n_rate):
            x[i], v[i], p00[i], p01[i], p11[i] = update_block(x[i], v[i], p00[i], p01[i], p11[i], z[i], m.r[i])
        for i in range(m.n_rate, m.dim_z):  # a quantity without rate: the block's first row alone
            r = m.r[i]
            k0 = p00[i] / (p00[i] + r)
            x[i] += k0 * (z[i] - x[i])
            p00[i] = (1 - k0) ** 2 * p00[i] + r * k0 * k0
        self.time_since_update = 0
        self.hits += 1
        self.hit_streak += 1
        self.score = score

    @property
    def state(self) -> np.ndarray:
        """x: the measured quantities, then their rates (the filterpy state vector)."""
        return np.array(self.x + self.v)

    def box(self) -> list[float]:
        return box_from(self.x)


def box_from(x) -> list[float]:
    """x1, y1, x2, y2 of a state whose first entries are u, v, s, r (NaN when s r <= 0). The published
    SORT gives NaN for s r < 0 and an infinite box for s r == 0 with s != 0, which its tracker then
    drops from the association but keeps in its list (an index mismatch); here both are NaN and the
    track is removed. A zero aspect ratio never arises from a real box."""
    sr = x[2] * x[3]
    if sr <= 0:
        return [math.nan] * 4
    w = math.sqrt(sr)
    h = x[2] / w
    return [x[0] - w / 2, x[1] - h / 2, x[0] + w / 2, x[1] + h / 2]


def box_of(x) -> np.ndarray:
    return np.array(box_from(x))


@dataclass
class Track:
    """A reported track: its id, filtered state x (measurement entries, then their rates) and counters."""
    id: int
    x: np.ndarray
    age: int
    hits: int
    hit_streak: int
    time_since_update: int
    score: float
    """Confidence of the last matched detection."""


def iou(a, b) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    inter = w * h
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in a (N, 4+) with every box in b (M, 4+), as x1, y1, x2, y2."""
    return np.array([[iou(p, q) for q in b] for p in a], dtype=float).reshape(len(a), len(b))


def associate(dets, predicted, iou_threshold: float):
    """(matches [(det, track)], unmatched dets, unmatched tracks), in the published SORT's orders.
    When every detection and every track has at most one candidate with IoU above the threshold, and
    there is at least one, those pairs are taken as they are, else Hungarian on -IoU; then pairs with
    IoU below the threshold are rejected, and their detection and track appended to the unmatched."""
    n_d, n_t = len(dets), len(predicted)
    if n_d == 0 or n_t == 0:
        return [], list(range(n_d)), list(range(n_t))
    ious = [[iou(d, t) for t in predicted] for d in dets]
    above = [[j for j, v in enumerate(row) if v > iou_threshold] for row in ious]
    col_counts = [0] * n_t
    for cols in above:
        for j in cols:
            col_counts[j] += 1
    if max(len(cols) for cols in above) == 1 and max(col_counts) == 1:
        pairs = [(i, cols[0]) for i, cols in enumerate(above) if cols]
    else:
        rows, cols = linear_sum_assignment(-np.array(ious))
        pairs = list(zip(rows.tolist(), cols.tolist()))
    paired_d = {d for d, _ in pairs}
    paired_t = {t for _, t in pairs}
    unmatched_d = [d for d in range(n_d) if d not in paired_d]
    unmatched_t = [t for t in range(n_t) if t not in paired_t]
    matches = []
    for d, t in pairs:
        if ious[d][t] < iou_threshold:
            unmatched_d.append(d)
            unmatched_t.append(t)
        else:
            matches.append((d, t))
    return matches, unmatched_d, unmatched_t


class Sort:
    def __init__(self, config: SortConfig = SortConfig()):
        self.config = config
        self.model = BoxModel(config.classic)
        self.tracks: list[KalmanTrack] = []
        self.frame_count = 0
        self.next_id = 1

    def measurement(self, det) -> list[float]:
        x1, y1, x2, y2, score = det
        w, h = x2 - x1, y2 - y1
        z = [x1 + w / 2, y1 + h / 2, w * h, w / h]
        return z if self.model.classic else z + [score]

    def update(self, dets: np.ndarray) -> list[Track]:
        """One frame: ``dets`` (N, 5) as x1, y1, x2, y2, score. Returns the tracks reported this frame."""
        c, m = self.config, self.model
        self.frame_count += 1
        predicted, alive = [], []
        for trk in self.tracks:
            trk.predict(m)
            box = trk.box()
            if not math.isnan(box[0]):
                predicted.append(box)
                alive.append(trk)
        self.tracks = alive
        rows = np.asarray(dets, dtype=float).reshape(-1, 5).tolist()
        matches, new_dets, _ = associate(rows, predicted, c.iou_threshold)
        for d, t in matches:
            self.tracks[t].update(self.measurement(rows[d]), m, rows[d][4])
        for d in new_dets:
            self.tracks.append(KalmanTrack(self.next_id, self.measurement(rows[d]), m, rows[d][4]))
            self.next_id += 1
        early = self.frame_count <= c.min_hits
        reported, kept = [], []
        for trk in reversed(self.tracks):  # newest first, as the published SORT reports and deletes
            if c.classic:
                show = trk.time_since_update < 1 and (trk.hit_streak >= c.min_hits or early)
            else:
                show = (trk.hits >= c.min_hits or early) and trk.time_since_update <= c.max_age
            if show:
                reported.append(Track(trk.id, trk.state, trk.age, trk.hits, trk.hit_streak, trk.time_since_update,
                                      trk.score))
            if trk.time_since_update <= c.max_age:
                kept.append(trk)
        self.tracks = kept[::-1]
        return reported[::-1]  # oldest first (ascending id); the order within a frame carries no meaning
