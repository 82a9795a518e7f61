"""TensorBoard event files of a learning run: loss, mean Q per head, epsilon and reward per axis as
block means over frames, and per finished episode its tracking length, immediate rewards and DQN share.
A block is ``block_frames`` frames (the bus registry's BLOCK_FRAMES, 250); what is left of an unfinished
block at close (a run shorter than one block, or the frames after the last whole block) is written as
one more point at the last frame seen, the mean over the frames it has.

    tensorboard --logdir runs/            # or the trainer's OUT folder

Written by the vectorised trainer, the learning-curve tool and the DQN service (``--tensorboard-dir``,
which the launcher's ``--tensorboard`` sets to REPORT/tensorboard); needs the tensorboard package
(``pip install -e '.[ecosystem]'``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from services.runtime.channels import BLOCK_FRAMES

BLOCK_TAGS = ("train/loss", "q/mean_max_yaw", "q/mean_max_pitch", "train/epsilon", "reward/yaw", "reward/pitch")


class TensorBoardMissing(RuntimeError):
    """Event files were asked for without the tensorboard package."""


class LearningLog:
    def __init__(self, folder: Path | str, block_frames: int = BLOCK_FRAMES):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise TensorBoardMissing("TensorBoard event files need the tensorboard package: "
                                     "pip install -e '.[ecosystem]'") from None
        self.writer = SummaryWriter(str(folder))
        self.block_frames = block_frames
        self._sums = np.zeros(6)  # loss, mean max-Q yaw, mean max-Q pitch, epsilon, reward yaw, reward pitch
        self._counts = np.zeros(6)
        self._last_frame: int | None = None

    def on_frame(self, frame: int, stats, rate) -> None:
        """One frame's learner_stats_t and the DQN's rate_cmd_t (Q values when it acted)."""
        values = [stats.loss if stats.updates else None,
                  max(rate.q_yaw) if rate.num_q_yaw else None, max(rate.q_pitch) if rate.num_q_pitch else None,
                  stats.epsilon, stats.reward_yaw, stats.reward_pitch]
        for i, v in enumerate(values):
            if v is not None:
                self._sums[i] += v
                self._counts[i] += 1
        self._last_frame = frame
        if frame % self.block_frames == 0:
            self._write_block(frame)

    def _write_block(self, frame: int) -> None:
        for i, tag in enumerate(BLOCK_TAGS):
            if self._counts[i]:
                self.writer.add_scalar(tag, self._sums[i] / self._counts[i], frame)
        self._sums[:] = 0
        self._counts[:] = 0

    def scalar(self, tag: str, value: float, frame: int) -> None:
        self.writer.add_scalar(tag, value, frame)

    def on_episode(self, frame: int, summary: dict) -> None:
        """A finished episode's TrialMetrics summary."""
        self.writer.add_scalar("episode/tracking_length", summary["tracking_length"], frame)
        self.writer.add_scalar("episode/immediate_reward_yaw", summary["immediate_reward_yaw"], frame)
        self.writer.add_scalar("episode/immediate_reward_pitch", summary["immediate_reward_pitch"], frame)
        self.writer.add_scalar("episode/dqn_share", summary["mux_share"].get("dqn", 0.0), frame)

    def close(self) -> None:
        """Writes the unfinished block's means (if any frame came since the last whole block), then closes."""
        if self._last_frame is not None and self._counts.any():
            self._write_block(self._last_frame)
        self.writer.close()
