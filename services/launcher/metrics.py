"""The paper's evaluation metrics, computed from TRACKS and MUX_STATUS messages (live or from a log).

- tracking length: frames until the target was lost beyond recovery (lost for more than
  ``lost_limit_frames`` in a row, the trial's end), or all frames when that never happened; also under
  the stricter criteria of ``SENSITIVITY_LOST_LIMITS`` (aqua_mrl ends an episode after 20 empty
  frames), from the same frames, for the sensitivity row of the reports;
- cumulative reward per axis: the sum of the reward's x (yaw) and y (pitch) terms over the trial;
- immediate reward average per axis: their mean over the frames with the target visible;
- share of frames per mux source (each frame's decision; the stops the mux sends by wall time while
  TRACKS are late are counted apart), the target's x_c values (for the study-3 histogram) and the mean
  detection confidence over the visible frames.

Everything is kept as running sums and counts (and block means of 250 frames for the report's plot),
so the launcher's memory stays flat over a run of any length.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

import aquatrack
from services.dqn.reward import RewardConfig, reward_terms
from services.runtime import channels as ch
from services.runtime.elementwise import logical_not, py_min, where

LOST_LIMIT_FRAMES = 250
"""Frames lost in a row after which the target is lost beyond recovery and a trial ends [frames]:
10 s at 25 Hz, longer than one turn of the spiral search (this project's choice; aqua_mrl uses 20)."""
SENSITIVITY_LOST_LIMITS = (20,)
"""Stricter lost-beyond-recovery criteria [frames] whose tracking length every summary also gives
(khalilv/aqua_mrl: ``empty_state_max_ = 20``)."""
HIST_BINS = 40
"""Bins of the target x_c histogram over [-1, 1]."""
HIST_EDGES = np.linspace(-1.0, 1.0, HIST_BINS + 1)
SOURCE_NAMES = {aquatrack.mux_status_t.SOURCE_STOP: "stop", aquatrack.mux_status_t.SOURCE_DQN: "dqn",
                aquatrack.mux_status_t.SOURCE_PID: "pid", aquatrack.mux_status_t.SOURCE_SPIRAL: "spiral",
                aquatrack.mux_status_t.SOURCE_RANDOM: "random"}


def lost_run_after(lost, lost_run):
    """Frames lost in a row after this frame (floats or arrays, as the functions below: TrialMetrics and the
    batched research stack both count with them)."""
    return where(lost, lost_run + 1, 0)


def newly_ended(lost_run, limit: int, ended):
    """Whether the trial ends at this frame under a lost limit: lost more than ``limit`` frames in a row, not
    ended before. Its tracking length is then ``frames - lost_run``: the frames before the loss began."""
    return logical_not(ended) & (lost_run > limit)


def x_bin(xc):
    """The target x_c histogram's bin of ``xc`` (np.histogram's over [-1, 1], the last bin closed); -1 outside."""
    inside = (xc >= -1.0) & (xc <= 1.0)
    return where(inside, py_min(HIST_BINS - 1, np.searchsorted(HIST_EDGES, where(inside, xc, 0.0), side="right") - 1), -1)


@dataclass
class TrialMetrics:
    lost_limit_frames: int = LOST_LIMIT_FRAMES
    reward: RewardConfig = field(default_factory=lambda: RewardConfig(lost_penalty=0.0))
    frames: int = 0
    visible_frames: int = 0
    lost_run: int = 0
    tracking_length: int | None = None
    strict_lengths: dict = field(default_factory=dict)
    """Tracking length under each stricter criterion of SENSITIVITY_LOST_LIMITS, once reached."""
    cumulative_yaw: float = 0.0
    cumulative_pitch: float = 0.0
    visible_yaw: float = 0.0
    visible_pitch: float = 0.0
    confidence_sum: float = 0.0
    target_x_sum: float = 0.0
    target_x_hist: np.ndarray = field(default_factory=lambda: np.zeros(HIST_BINS, dtype=np.int64))
    block_means: list = field(default_factory=list)
    """(yaw, pitch) mean reward term of each finished block of ch.BLOCK_FRAMES frames."""
    _block: list = field(default_factory=lambda: [0.0, 0.0])
    sources: Counter = field(default_factory=Counter)
    """Who drove, one count per frame's decision (MUX_STATUS with a frame_seq)."""
    stale_stops: int = 0
    """Stops the mux sent by wall time while TRACKS were late (frame_seq -1): a loaded machine's or a
    hung detector's, not the controllers'; counted apart so that the shares depend on the frames only."""
    closed: bool = False
    """Set when the trial has ended: later messages (the stack winding down) are not counted."""

    def on_tracks(self, msg: aquatrack.track_list_t) -> None:
        if self.closed:
            return
        self.frames += 1
        xc, yc, _area, _ratio, conf = msg.target_state
        ry, rp = reward_terms(xc, yc, conf, msg.target_lost, self.reward)
        self.cumulative_yaw += ry
        self.cumulative_pitch += rp
        self._block[0] += ry
        self._block[1] += rp
        if self.frames % ch.BLOCK_FRAMES == 0:
            self.block_means.append((self._block[0] / ch.BLOCK_FRAMES, self._block[1] / ch.BLOCK_FRAMES))
            self._block = [0.0, 0.0]
        self.lost_run = lost_run_after(msg.target_lost, self.lost_run)
        if newly_ended(self.lost_run, self.lost_limit_frames, self.tracking_length is not None):
            self.tracking_length = self.frames - self.lost_run
        for limit in SENSITIVITY_LOST_LIMITS:
            if newly_ended(self.lost_run, limit, limit in self.strict_lengths):
                self.strict_lengths[limit] = self.frames - self.lost_run
        if not msg.target_lost:
            self.visible_frames += 1
            self.visible_yaw += ry
            self.visible_pitch += rp
            self.confidence_sum += conf
            self.target_x_sum += xc
            if (b := x_bin(xc)) >= 0:
                self.target_x_hist[b] += 1

    def on_mux(self, msg: aquatrack.mux_status_t) -> None:
        if not self.frames or self.closed:  # the stops before the first frame (the stack starting up) are not the trial's
            return
        if msg.frame_seq < 0:  # a stop the mux sends by wall time while no TRACKS come: not a frame's decision
            self.stale_stops += 1
        else:
            self.sources[SOURCE_NAMES.get(msg.source, str(msg.source))] += 1

    def summary(self) -> dict:
        n_vis = max(1, self.visible_frames)
        total_src = max(1, sum(self.sources.values()))
        return {
            "frames": self.frames,
            "tracking_length": self.tracking_length if self.tracking_length is not None else self.frames,
            "lost_beyond_recovery": self.tracking_length is not None,
            "tracking_length_by_lost_limit": {
                str(limit): self.strict_lengths.get(limit, self.frames if self.tracking_length is None
                                                     else self.tracking_length) for limit in SENSITIVITY_LOST_LIMITS},
            "lost_by_lost_limit": {str(limit): limit in self.strict_lengths for limit in SENSITIVITY_LOST_LIMITS},
            "visible_frames": self.visible_frames,
            "cumulative_reward_yaw": float(self.cumulative_yaw),
            "cumulative_reward_pitch": float(self.cumulative_pitch),
            "immediate_reward_yaw": float(self.visible_yaw / n_vis),
            "immediate_reward_pitch": float(self.visible_pitch / n_vis),
            "mux_share": {k: v / total_src for k, v in sorted(self.sources.items())},
            "stale_tracks_stops": self.stale_stops,
            "confidence_mean": float(self.confidence_sum / self.visible_frames) if self.visible_frames else 0.0,
            "target_x_mean": float(self.target_x_sum / self.visible_frames) if self.visible_frames else 0.0,
            "target_x_hist": self.target_x_hist.tolist(),
        }
