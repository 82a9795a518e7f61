"""SORT (Bewley et al., "Simple Online and Realtime Tracking", ICIP 2016), written from the paper.

Each track is a constant-velocity Kalman filter over a box state (filterpy's equations, batched);
detections are associated to predicted tracks by IoU with the Hungarian method (scipy), matches
below the IoU threshold are rejected, unmatched detections start tracks, and tracks unmatched for
more than max_age frames die.

Two state layouts:
- classic (the SORT paper): x = [u, v, s, r, u', v', s'], z = [u, v, s, r] (centre, area, aspect);
  a track is reported only in a frame where it was matched and has hit_streak >= min_hits, or while
  the frame number is <= min_hits; defaults max_age=1, min_hits=3, iou_threshold=0.3;
- paper (the diver-tracking paper): x = [u, v, s, r, c] and their rates, z = [u, v, s, r, c] (pixels;
  the track list normalises them to x_c, y_c, area),
  the detection confidence c filtered too; a track is reported from its min_hits-th hit while it
  lives, predicted through detection gaps (frames_since_update > 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from services.runtime.config import param


@dataclass(frozen=True)
class SortConfig:
    classic: bool = param(False, "classic SORT: 7-D state, report rule and defaults of the SORT paper")
    max_age: int = param(25, "frames a track survives without a match [frames] (classic SORT: 1)")
    min_hits: int = param(3, "matches before a track is reported [count]")
    iou_threshold: float = param(0.3, "smallest IoU of an accepted match [-]")


class BoxModel:
    """Matrices of one state layout: F, H, Q, R, initial P, and box <-> measurement conversions."""

    def __init__(self, classic: bool):
        self.classic = classic
        n_meas = 4 if classic else 5
        n_rate = 3 if classic else 5   # classic SORT has no rate for the aspect ratio
        self.dim_z, self.dim_x = n_meas, n_meas + n_rate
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


def box_of(x: np.ndarray) -> np.ndarray:
    """x1, y1, x2, y2 of a state whose first entries are u, v, s, r."""
    w = np.sqrt(x[2] * x[3]) if x[2] * x[3] > 0 else np.nan
    return np.array([x[0] - w / 2, x[1] - x[2] / w / 2, x[0] + w / 2, x[1] + x[2] / w / 2])


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in a (N, 4+) with every box in b (M, 4+), as x1, y1, x2, y2."""
    ax1, ay1, ax2, ay2 = (a[:, i:i + 1] for i in range(4))
    bx1, by1, bx2, by2 = (b[None, :, i] for i in range(4))
    w = np.maximum(0.0, np.minimum(ax2, bx2) - np.maximum(ax1, bx1))
    h = np.maximum(0.0, np.minimum(ay2, by2) - np.maximum(ay1, by1))
    inter = w * h
    union = (ax2 - ax1) * (ay2 - ay1) + (bx2 - bx1) * (by2 - by1) - inter
    return inter / np.maximum(union, 1e-12)


def associate(dets: np.ndarray, predicted: np.ndarray, iou_threshold: float):
    """(matches [(det, track)], unmatched dets, unmatched tracks). When every detection and track has
    at most one candidate above the threshold the pairing is taken as is, else Hungarian on -IoU."""
    if len(predicted) == 0 or len(dets) == 0:
        return [], list(range(len(dets))), list(range(len(predicted)))
    iou = iou_matrix(dets, predicted)
    above = iou > iou_threshold
    if above.sum(axis=1).max() <= 1 and above.sum(axis=0).max() <= 1:
        pairs = np.argwhere(above)
    else:
        rows, cols = linear_sum_assignment(-iou)
        pairs = np.stack([rows, cols], axis=1)
    matches = [(int(d), int(t)) for d, t in pairs if iou[d, t] >= iou_threshold]
    matched_d = {d for d, _ in matches}
    matched_t = {t for _, t in matches}
    return (matches, [d for d in range(len(dets)) if d not in matched_d],
            [t for t in range(len(predicted)) if t not in matched_t])


class Sort:
    """All tracks of a sequence, held as arrays so that predict and update run once per frame for all
    tracks: the same equations as filterpy's ``predict`` and ``update`` (Joseph-form covariance),
    batched over tracks (tests check them against filterpy); per-track calls would cost the speed
    target."""

    def __init__(self, config: SortConfig = SortConfig()):
        self.config = config
        self.model = m = BoxModel(config.classic)
        self.x = np.zeros((0, m.dim_x))
        self.P = np.zeros((0, m.dim_x, m.dim_x))
        self.ids = np.zeros(0, int)
        self.age = np.zeros(0, int)
        self.hits = np.zeros(0, int)
        self.hit_streak = np.zeros(0, int)
        self.time_since_update = np.zeros(0, int)
        self.score = np.zeros(0)
        self.frame_count = 0
        self.next_id = 1

    def __len__(self) -> int:
        return len(self.ids)

    def _keep(self, mask: np.ndarray) -> None:
        if mask.all():
            return
        for name in ("x", "P", "ids", "age", "hits", "hit_streak", "time_since_update", "score"):
            setattr(self, name, getattr(self, name)[mask])

    def predict(self) -> np.ndarray:
        """Predicts every track one frame ahead; returns their boxes (N, 4)."""
        m, dz = self.model, self.model.dim_z
        shrinking = self.x[:, 2] + self.x[:, dz + 2] <= 0
        self.x[shrinking, dz + 2] = 0.0  # never predict a negative area
        self.x = self.x @ m.F.T                            # x = F x
        self.P = m.F @ self.P @ m.F.T + m.Q                # P = F P F' + Q
        self.age += 1
        self.hit_streak[self.time_since_update > 0] = 0
        self.time_since_update += 1
        return self.boxes()

    def update_tracks(self, idx: np.ndarray, z: np.ndarray) -> None:
        """Kalman update of tracks ``idx`` with measurements ``z`` (k, dim_z)."""
        m, dz = self.model, self.model.dim_z
        x, P = self.x[idx], self.P[idx]
        y = z - x[:, :dz]                                  # residual z - H x  (H = [I 0] selects)
        S = P[:, :dz, :dz] + m.R                           # H P H' + R
        PHt = P[:, :, :dz]                                 # P H'
        K = np.linalg.solve(S, PHt.transpose(0, 2, 1)).transpose(0, 2, 1)  # P H' S^-1 (S symmetric)
        x = x + np.einsum("kij,kj->ki", K, y)
        # (I - K H) P (I - K H)' + K R K' (filterpy's Joseph form), with H P = P[:dz] and P H' = PHt
        KHP = K @ P[:, :dz, :]
        P = P - KHP - KHP.transpose(0, 2, 1) + K @ (S) @ K.transpose(0, 2, 1)
        self.x[idx], self.P[idx] = x, P
        self.time_since_update[idx] = 0
        self.hits[idx] += 1
        self.hit_streak[idx] += 1

    def boxes(self) -> np.ndarray:
        s, r = self.x[:, 2], self.x[:, 3]
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.sqrt(s * r)
            h = s / w
        u, v = self.x[:, 0], self.x[:, 1]
        return np.stack([u - w / 2, v - h / 2, u + w / 2, v + h / 2], axis=1)

    def _add(self, z: np.ndarray, scores: np.ndarray) -> None:
        m, k = self.model, len(z)
        x = np.zeros((k, m.dim_x))
        x[:, :m.dim_z] = z
        self.x = np.concatenate([self.x, x])
        self.P = np.concatenate([self.P, np.broadcast_to(m.P0, (k, m.dim_x, m.dim_x))])
        self.ids = np.concatenate([self.ids, np.arange(self.next_id, self.next_id + k)])
        self.next_id += k
        for name, value in (("age", 0), ("hits", 1), ("hit_streak", 1), ("time_since_update", 0)):
            setattr(self, name, np.concatenate([getattr(self, name), np.full(k, value)]))
        self.score = np.concatenate([self.score, scores])

    def measurements(self, dets: np.ndarray) -> np.ndarray:
        w, h = dets[:, 2] - dets[:, 0], dets[:, 3] - dets[:, 1]
        cols = [dets[:, 0] + w / 2, dets[:, 1] + h / 2, w * h, w / h]
        if not self.model.classic:
            cols.append(dets[:, 4])
        return np.stack(cols, axis=1)

    def update(self, dets: np.ndarray) -> list[Track]:
        """One frame: ``dets`` (N, 5) as x1, y1, x2, y2, score. Returns the tracks reported this frame."""
        c = self.config
        self.frame_count += 1
        predicted = self.predict()
        finite = np.all(np.isfinite(predicted), axis=1)
        if not finite.all():
            self._keep(finite)
            predicted = predicted[finite]
        dets = np.asarray(dets, dtype=float).reshape(-1, 5)
        matches, new_dets, _ = associate(dets, predicted, c.iou_threshold)
        z = self.measurements(dets)
        if matches:
            d_idx = np.array([d for d, _ in matches])
            t_idx = np.array([t for _, t in matches])
            self.update_tracks(t_idx, z[d_idx])
            self.score[t_idx] = dets[d_idx, 4]
        if new_dets:
            self._add(z[new_dets], dets[new_dets, 4])
        if c.classic:
            show = (self.time_since_update < 1) & ((self.hit_streak >= c.min_hits) | (self.frame_count <= c.min_hits))
        else:
            show = (self.hits >= c.min_hits) | (self.frame_count <= c.min_hits)
        show &= self.time_since_update <= c.max_age
        reported = [Track(int(self.ids[i]), self.x[i].copy(), int(self.age[i]), int(self.hits[i]),
                          int(self.hit_streak[i]), int(self.time_since_update[i]), float(self.score[i]))
                    for i in np.flatnonzero(show)]
        self._keep(self.time_since_update <= c.max_age)
        return reported
