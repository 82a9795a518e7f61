"""The paper's evaluation metrics, computed from TRACKS and MUX_STATUS messages (live or from a log).

- tracking length: frames until the target was lost beyond recovery (lost for more than
  ``lost_limit_frames`` in a row, the trial's end), or all frames when that never happened;
- cumulative reward per axis: the sum of the reward's x (yaw) and y (pitch) terms over the trial;
- immediate reward average per axis: their mean over the frames with the target visible;
- share of frames per mux source, the target's x_c values (for the study-3 histogram) and the mean
  detection confidence over the visible frames.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

import aquatrack
from services.dqn.reward import RewardConfig, reward_terms

HIST_BINS = 40
"""Bins of the target x_c histogram over [-1, 1]."""
SOURCE_NAMES = {aquatrack.mux_status_t.SOURCE_STOP: "stop", aquatrack.mux_status_t.SOURCE_DQN: "dqn",
                aquatrack.mux_status_t.SOURCE_PID: "pid", aquatrack.mux_status_t.SOURCE_SPIRAL: "spiral",
                aquatrack.mux_status_t.SOURCE_RANDOM: "random"}


@dataclass
class TrialMetrics:
    lost_limit_frames: int = 250
    reward: RewardConfig = field(default_factory=lambda: RewardConfig(lost_penalty=0.0))
    frames: int = 0
    visible_frames: int = 0
    lost_run: int = 0
    tracking_length: int | None = None
    reward_yaw: list[float] = field(default_factory=list)
    reward_pitch: list[float] = field(default_factory=list)
    target_x: list[float] = field(default_factory=list)
    confidence: list[float] = field(default_factory=list)
    sources: Counter = field(default_factory=Counter)
    closed: bool = False
    """Set when the trial has ended: later messages (the stack winding down) are not counted."""

    def on_tracks(self, msg: aquatrack.track_list_t) -> None:
        if self.closed:
            return
        self.frames += 1
        xc, yc, _area, _ratio, conf = msg.target_state
        ry, rp = reward_terms(xc, yc, conf, msg.target_lost, self.reward)
        self.reward_yaw.append(ry)
        self.reward_pitch.append(rp)
        if msg.target_lost:
            self.lost_run += 1
            if self.tracking_length is None and self.lost_run > self.lost_limit_frames:
                self.tracking_length = self.frames - self.lost_run
        else:
            self.lost_run = 0
            self.visible_frames += 1
            self.target_x.append(xc)
            self.confidence.append(conf)

    def on_mux(self, msg: aquatrack.mux_status_t) -> None:
        if self.frames and not self.closed:  # the stops before the first frame (the stack starting up) are not the trial's
            self.sources[SOURCE_NAMES.get(msg.source, str(msg.source))] += 1

    def summary(self) -> dict:
        visible = [i for i, x in enumerate(self.reward_yaw) if x > 0]
        n_vis = max(1, len(visible))
        total_src = max(1, sum(self.sources.values()))
        return {
            "frames": self.frames,
            "tracking_length": self.tracking_length if self.tracking_length is not None else self.frames,
            "lost_beyond_recovery": self.tracking_length is not None,
            "visible_frames": self.visible_frames,
            "cumulative_reward_yaw": float(sum(self.reward_yaw)),
            "cumulative_reward_pitch": float(sum(self.reward_pitch)),
            "immediate_reward_yaw": float(sum(self.reward_yaw[i] for i in visible) / n_vis),
            "immediate_reward_pitch": float(sum(self.reward_pitch[i] for i in visible) / n_vis),
            "mux_share": {k: v / total_src for k, v in sorted(self.sources.items())},
            "confidence_mean": float(np.mean(self.confidence)) if self.confidence else 0.0,
            "target_x_hist": np.histogram(self.target_x, bins=HIST_BINS, range=(-1.0, 1.0))[0].tolist(),
        }
