"""The real-time RL state with history (the paper's Sec. RL Controller).

Each step contributes [x_c, y_c, area, v_l, a_yaw, a_pitch]: the filtered target centre, its area
(normalised), the PID's forward-speed command and the previous action (yaw, pitch rates, normalised).
The last H steps are stacked, oldest first, so that the history is longer than the actuation delay
and the augmented state is Markov again.
"""
from __future__ import annotations

from collections import deque

import numpy as np

FEATURES = ("x_c", "y_c", "area", "speed_cmd", "prev_yaw_rate", "prev_pitch_rate")


def state_scales(area_scale: float, speed_scale_m_s: float, rate_scale_rad_s: float) -> np.ndarray:
    """The divisor of each feature of FEATURES (float32)."""
    return np.array([1.0, 1.0, area_scale, speed_scale_m_s, rate_scale_rad_s, rate_scale_rad_s], np.float32)


def step_features(values, scales: np.ndarray) -> np.ndarray:
    """One step's features [..., 6] (in FEATURES order, any leading shape) as float32, divided by the
    scales: one source for HistoryState and the batched research stack."""
    return np.asarray(values).astype(np.float32) / scales


class HistoryState:
    def __init__(self, history: int, area_scale: float, speed_scale_m_s: float, rate_scale_rad_s: float):
        if history < 1:
            raise ValueError(f"history must be >= 1, got {history}")
        self.history = history
        self.scales = state_scales(area_scale, speed_scale_m_s, rate_scale_rad_s)
        self._steps: deque = deque(maxlen=history)

    @property
    def dim(self) -> int:
        return self.history * len(FEATURES)

    def reset(self) -> None:
        self._steps.clear()

    def push(self, x_c: float, y_c: float, area: float, speed_cmd_m_s: float, prev_yaw_rad_s: float,
             prev_pitch_rad_s: float) -> np.ndarray:
        """Adds the newest step and returns the stacked state (oldest first). After a reset the
        history is filled with copies of the first step, so the state never mixes in stale frames."""
        step = step_features(np.array([x_c, y_c, area, speed_cmd_m_s, prev_yaw_rad_s, prev_pitch_rad_s]), self.scales)
        if not self._steps:
            self._steps.extend([step] * self.history)
        else:
            self._steps.append(step)
        return np.concatenate(self._steps)
