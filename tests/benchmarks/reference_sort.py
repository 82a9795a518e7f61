"""A per-track SORT in the style of the published implementation: one filterpy KalmanFilter object per
track, predicted and updated one by one, the same association and output rule. It is the baseline the
tracker benchmark measures against, and the tests check that the batched tracker matches it exactly.
"""
from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from services.detector.sort import BoxModel, SortConfig, associate, box_of


class PerTrackSort:
    def __init__(self, config: SortConfig):
        self.config, self.model = config, BoxModel(config.classic)
        self.tracks: list[dict] = []
        self.frame_count = 0
        self.next_id = 1

    def _new(self, z: np.ndarray) -> dict:
        m = self.model
        kf = KalmanFilter(dim_x=m.dim_x, dim_z=m.dim_z)
        kf.F, kf.H, kf.R, kf.Q, kf.P = m.F.copy(), m.H.copy(), m.R.copy(), m.Q.copy(), m.P0.copy()
        kf.x[:m.dim_z, 0] = z
        trk = {"kf": kf, "id": self.next_id, "hits": 1, "hit_streak": 1, "tsu": 0}
        self.next_id += 1
        return trk

    def update(self, dets: np.ndarray) -> list[tuple[int, np.ndarray]]:
        c, m = self.config, self.model
        self.frame_count += 1
        predicted, alive = [], []
        for trk in self.tracks:
            kf = trk["kf"]
            if kf.x[2, 0] + kf.x[m.dim_z + 2, 0] <= 0:
                kf.x[m.dim_z + 2, 0] = 0.0
            kf.predict()
            if trk["tsu"] > 0:
                trk["hit_streak"] = 0
            trk["tsu"] += 1
            box = box_of(kf.x[:, 0])
            if np.all(np.isfinite(box)):
                predicted.append(box)
                alive.append(trk)
        self.tracks = alive
        dets = np.asarray(dets, float).reshape(-1, 5)
        matches, new, _ = associate(dets, np.array(predicted).reshape(-1, 4), c.iou_threshold)
        for d, t in matches:
            x1, y1, x2, y2, score = dets[d]
            w, h = x2 - x1, y2 - y1
            z = [x1 + w / 2, y1 + h / 2, w * h, w / h] + ([] if c.classic else [score])
            trk = self.tracks[t]
            trk["kf"].update(np.array(z))
            trk["tsu"], trk["hits"], trk["hit_streak"] = 0, trk["hits"] + 1, trk["hit_streak"] + 1
        for d in new:
            x1, y1, x2, y2, score = dets[d]
            w, h = x2 - x1, y2 - y1
            self.tracks.append(self._new(np.array([x1 + w / 2, y1 + h / 2, w * h, w / h] + ([] if c.classic else [score]))))
        out = []
        for trk in self.tracks:
            if trk["tsu"] < 1 and (trk["hit_streak"] >= c.min_hits or self.frame_count <= c.min_hits):
                out.append((trk["id"], box_of(trk["kf"].x[:, 0])))
        self.tracks = [t for t in self.tracks if t["tsu"] <= c.max_age]
        return out
