"""Pure core of the spiral search (no LCM).

While the target is visible it remembers on which side (x_c sign) and at which height (y_c sign) it
was. Once lost, it sweeps in segments that alternate axis: yaw toward the last-seen side for T0, pitch
toward the last-seen height for T0, yaw the other way for 2 T0, pitch the other way for 2 T0, yaw back
for 4 T0, ... (each axis's durations double and its direction alternates), up to a longest segment.
Re-acquiring the target resets the search. Time comes from message utime.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import aquatrack
from services.runtime.config import param


@dataclass(frozen=True)
class SpiralConfig:
    yaw_rate_rad_s: float = param(0.35, "yaw rate during yaw segments [rad/s]")
    pitch_rate_rad_s: float = param(0.2, "pitch rate during pitch segments [rad/s]")
    first_duration_s: float = param(1.0, "duration T0 of the first yaw and the first pitch segment [s]")
    growth: float = param(2.0, "factor between successive durations on one axis [-] (doubling)")
    max_duration_s: float = param(16.0, "longest segment [s]")


@dataclass(frozen=True)
class Segment:
    axis: str
    """'yaw' or 'pitch'."""
    direction: int
    """+1 or -1 (positive yaw turns right, positive pitch nose down)."""
    duration_s: float


def segments(first_yaw_dir: int, first_pitch_dir: int, cfg: SpiralConfig):
    """The endless segment sequence of one search."""
    # past this k every duration is the longest one: growth ** k never grows without bound (no overflow)
    k_longest = max(0, math.ceil(math.log(cfg.max_duration_s / cfg.first_duration_s) / math.log(cfg.growth))) \
        if cfg.growth > 1 and cfg.max_duration_s > cfg.first_duration_s else 0
    k = 0
    while True:
        duration = min(cfg.max_duration_s, cfg.first_duration_s * cfg.growth ** min(k, k_longest))
        sign = 1 if k % 2 == 0 else -1
        yield Segment("yaw", first_yaw_dir * sign, duration)
        yield Segment("pitch", first_pitch_dir * sign, duration)
        k += 1


class SpiralCore:
    def __init__(self, config: SpiralConfig):
        self.config = config
        self.last_x_sign = 1
        self.last_y_sign = 1
        self._search = None
        self._segment: Segment | None = None
        self._segment_end_us = 0

    def step(self, tracks: aquatrack.track_list_t) -> aquatrack.rate_cmd_t:
        """The search's rate for the frame of ``tracks`` (time: its utime); invalid while the target is seen."""
        cmd = aquatrack.rate_cmd_t()
        cmd.utime, cmd.frame_seq, cmd.source = tracks.utime, tracks.frame_seq, aquatrack.rate_cmd_t.SOURCE_SPIRAL
        cmd.yaw_action = cmd.pitch_action = -1
        if not tracks.target_lost:
            xc, yc = tracks.target_state[0], tracks.target_state[1]
            if xc != 0:
                self.last_x_sign = int(math.copysign(1, xc))
            if yc != 0:
                self.last_y_sign = int(math.copysign(1, yc))
            self._search = None  # re-acquired: the next loss starts a fresh search
            cmd.valid = False
            return cmd
        t_us = tracks.utime  # whole microseconds: segment ends fall exactly on frame times
        if self._search is not None and (
                t_us < self._segment_end_us - round(self._segment.duration_s * 1e6)
                or t_us > self._segment_end_us + round(2e6 * self.config.max_duration_s)):
            # time went back (a restarted camera or simulator) or leapt ahead by more than two longest
            # segments (a forged or corrupt utime): search afresh instead of walking every segment between
            self._search = None
        if self._search is None:
            self._search = segments(self.last_x_sign, self.last_y_sign, self.config)
            self._segment = next(self._search)
            self._segment_end_us = t_us + round(self._segment.duration_s * 1e6)
        while t_us >= self._segment_end_us:
            self._segment = next(self._search)
            self._segment_end_us += round(self._segment.duration_s * 1e6)
        seg = self._segment
        cmd.valid = True
        if seg.axis == "yaw":
            cmd.yaw_rate_rad_s = seg.direction * self.config.yaw_rate_rad_s
        else:
            cmd.pitch_rate_rad_s = seg.direction * self.config.pitch_rate_rad_s
        return cmd
