"""Pure core of the detector service (no LCM): frames or oracle detections in, detections and the
track list with one selected target out.

Single-object tracking on top of SORT: the current target is kept while its track lives; otherwise
the reported track with the highest confidence x area becomes the target; with none, the target is
lost. Bad input (wrong size or encoding, a corrupt JPEG, empty frames) raises InputError; NaN or
inverted boxes are skipped and counted in ``skipped_boxes``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import aquatrack
from services.detector import BACKENDS
from services.detector.sort import Sort, SortConfig, Track, box_of
from services.runtime.config import param
from services.runtime.errors import InputError
from services.runtime.messages import decode_image, detection_list


def pixel_state(state, width: int, height: int) -> list[float]:
    """Centre u, v [px], area s [px^2] and aspect ratio r of a track_t state (x_c, y_c in [-1, 1], area
    fraction, ratio): the inverse of DetectorCore's normalisation; sort.box_from makes the box of it."""
    xc, yc, area, ratio = state[:4]
    return [(xc + 1) * width / 2, (yc + 1) * height / 2, area * width * height, ratio]


SOURCES = {"oracle": aquatrack.detection_list_t.SOURCE_ORACLE, "color": aquatrack.detection_list_t.SOURCE_COLOR,
           "cnn": aquatrack.detection_list_t.SOURCE_CNN, "yolo": aquatrack.detection_list_t.SOURCE_YOLO}


@dataclass(frozen=True)
class DetectorConfig:
    backend: str = param("oracle", f"detector backend: {', '.join(BACKENDS)} (oracle: track the simulator's detections)",
                         choices=BACKENDS)
    width_px: int = param(320, "expected image width [px]; other sizes are rejected")
    height_px: int = param(240, "expected image height [px]")
    min_confidence: float = param(0.3, "detections below this confidence are not tracked [-]")
    weak_half: str = param("", "study 3's stated weakness (results/study3/PLAN.md, 2026-12-25): the image half "
                               "(left_half, right_half; '' none) whose detections report their confidence times "
                               "--weak-half-confidence-factor, after the --min-confidence gate (recall unchanged)",
                           choices=("", "left_half", "right_half"))
    weak_half_confidence_factor: float = param(1.0, "the factor on the weak half's confidence, in (0, 1] [-]")


def weaken_confidence(dets, weak_half: str, factor: float, width_px: int) -> np.ndarray:
    """Detection rows (..., 5) x1, y1, x2, y2, confidence [px] with the confidence of those whose box centre lies in
    ``weak_half`` (left_half: x < width / 2, right_half: x > width / 2) times ``factor`` (DetectorConfig.weak_half);
    NaN rows stay NaN. One place for the service's detector and the batched engine's tracker."""
    dets = np.asarray(dets, float)
    if not weak_half or factor == 1.0:
        return dets
    centre = (dets[..., 0] + dets[..., 2]) / 2
    weak = centre < width_px / 2 if weak_half == "left_half" else centre > width_px / 2
    out = dets.copy()
    out[..., 4] = np.where(weak, dets[..., 4] * factor, dets[..., 4])
    return out


class DetectorCore:
    def __init__(self, config: DetectorConfig, sort: SortConfig, detector=None):
        if config.backend not in BACKENDS:
            raise ValueError(f"unknown backend {config.backend!r}; valid: {', '.join(BACKENDS)}")
        if not 0.0 < config.weak_half_confidence_factor <= 1.0:
            raise ValueError(f"--weak-half-confidence-factor {config.weak_half_confidence_factor}: in (0, 1]")
        if config.backend != "oracle" and detector is None:
            raise ValueError(f"backend {config.backend!r} needs a detector object")
        self.config, self.detector = config, detector
        self.tracker = Sort(sort)
        self.target_id = -1
        self.frames_lost = 0
        self.skipped_boxes = 0

    def clean(self, dets: np.ndarray) -> np.ndarray:
        """Drops (and counts) non-finite, inverted or empty boxes and low-confidence detections."""
        dets = np.asarray(dets, float).reshape(-1, 5)
        ok = np.all(np.isfinite(dets), axis=1) & (dets[:, 2] > dets[:, 0]) & (dets[:, 3] > dets[:, 1])
        self.skipped_boxes += int((~ok).sum())
        dets = dets[ok]
        return dets[dets[:, 4] >= self.config.min_confidence]

    def step_image(self, image: aquatrack.image_t):
        rgb = decode_image(image, self.config.width_px, self.config.height_px)
        return self._track(self.detector.detect(rgb), image.utime, image.frame_seq, image.width, image.height)

    def step_detections(self, dets_msg: aquatrack.detection_list_t):
        if (dets_msg.image_width, dets_msg.image_height) != (self.config.width_px, self.config.height_px):
            raise InputError(f"detections for a {dets_msg.image_width}x{dets_msg.image_height} image, "
                             f"expected {self.config.width_px}x{self.config.height_px}")
        dets = np.array([[d.x1, d.y1, d.x2, d.y2, d.confidence] for d in dets_msg.detections], float)
        return self._track(dets, dets_msg.utime, dets_msg.frame_seq, dets_msg.image_width, dets_msg.image_height)

    def _track(self, raw: np.ndarray, utime: int, frame_seq: int, width: int, height: int):
        c = self.config
        dets = weaken_confidence(self.clean(raw), c.weak_half, c.weak_half_confidence_factor, c.width_px)
        det_msg = detection_list(dets, utime, frame_seq, width, height, SOURCES[self.config.backend])
        reported = self.tracker.update(dets)
        tracks_msg = self.track_list(reported, utime, frame_seq, width, height)
        return det_msg, tracks_msg

    def _normalised(self, trk: Track, width: int, height: int) -> tuple[list[float], list[float]]:
        """State and per-frame rates as x_c, y_c in [-1, 1] from the centre, area fraction, ratio, confidence."""
        n = self.tracker.model.dim_z
        scale = np.array([2.0 / width, 2.0 / height, 1.0 / (width * height), 1.0, 1.0])
        value = np.array([trk.x[0], trk.x[1], trk.x[2], trk.x[3], trk.x[4] if n == 5 else trk.score])
        state = (value - np.array([width / 2, height / 2, 0, 0, 0])) * scale
        rates = np.zeros(5)
        rates[:3] = trk.x[n:n + 3] * scale[:3]
        if n == 5:
            rates[3:] = trk.x[n + 3:n + 5]
        return state.tolist(), rates.tolist()

    def track_list(self, reported: list[Track], utime: int, frame_seq: int, width: int, height: int):
        msg = aquatrack.track_list_t()
        msg.utime, msg.frame_seq, msg.image_width, msg.image_height = utime, frame_seq, width, height
        best, best_score, current = None, -1.0, None
        for trk in reported:
            t = aquatrack.track_t()
            t.id = trk.id
            t.state, t.rate = self._normalised(trk, width, height)
            t.age, t.hits, t.hit_streak, t.frames_since_update = trk.age, trk.hits, trk.hit_streak, trk.time_since_update
            msg.tracks.append(t)
            if trk.id == self.target_id:
                current = (t, trk)
            score = max(t.state[4], 0.0) * max(t.state[2], 0.0)
            if score > best_score:
                best, best_score = (t, trk), score
        msg.num_tracks = len(msg.tracks)
        chosen = current or best
        if chosen is None:
            self.target_id = -1
            self.frames_lost += 1
            msg.target_id, msg.target_lost = -1, True
            msg.target_state, msg.target_box = [0.0] * 5, [0.0] * 4
        else:
            t, trk = chosen
            self.target_id, self.frames_lost = t.id, 0
            msg.target_id, msg.target_lost = t.id, False
            msg.target_state = list(t.state)
            msg.target_box = box_of(trk.x).tolist()
        msg.frames_lost = self.frames_lost
        return msg
