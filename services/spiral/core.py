"""Pure core of the spiral search (no LCM).

While the target is visible it remembers on which side (x_c sign) and at which height (y_c sign) it
was. Once lost, it sweeps in segments that alternate axis: yaw toward the last-seen side for T0, pitch
toward the last-seen height for T0, yaw the other way for 2 T0, pitch the other way for 2 T0, yaw back
for 4 T0, ... (each axis's durations double and its direction alternates), up to a longest segment.
Re-acquiring the target resets the search. Time comes from message utime.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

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


def longest_k(cfg: SpiralConfig) -> int:
    """Past this k every duration is the longest one: growth ** k never grows without bound (no overflow)."""
    return max(0, math.ceil(math.log(cfg.max_duration_s / cfg.first_duration_s) / math.log(cfg.growth))) \
        if cfg.growth > 1 and cfg.max_duration_s > cfg.first_duration_s else 0


def segment_at(n, first_yaw_dir, first_pitch_dir, cfg: SpiralConfig, k_longest: int | None = None):
    """Segment n (0, 1, 2, ...) of a search, on ints or integer arrays (one source for SpiralCore and the
    batched research stack): (is a yaw segment, direction +1/-1, duration [s]). Segments 2k and 2k + 1 are
    the k-th yaw and pitch segments: duration T0 growth^k up to the longest, direction the first one's
    for even k, the other for odd k."""
    k_longest = longest_k(cfg) if k_longest is None else k_longest
    k = n // 2
    is_yaw = n % 2 == 0
    duration = np.minimum(cfg.max_duration_s, cfg.first_duration_s * cfg.growth ** np.minimum(k, k_longest))
    sign = np.where(k % 2 == 0, 1, -1)
    return is_yaw, np.where(is_yaw, first_yaw_dir, first_pitch_dir) * sign, duration


def segments(first_yaw_dir: int, first_pitch_dir: int, cfg: SpiralConfig):
    """The endless segment sequence of one search."""
    k_longest = longest_k(cfg)
    for n in itertools.count():
        is_yaw, direction, duration = segment_at(n, first_yaw_dir, first_pitch_dir, cfg, k_longest)
        yield Segment("yaw" if is_yaw else "pitch", int(direction), float(duration))


def where(cond, a, b):
    """``np.where``; for a scalar condition the plain conditional (no array overhead in SpiralCore)."""
    if type(cond) is bool or type(cond) is np.bool_:
        return a if cond else b
    return np.where(cond, a, b)


def remembered_sign(previous, value):
    """The last-seen side: the sign of ``value`` (+1/-1), or ``previous`` where it is 0 (floats or arrays;
    a float result where the sign is taken)."""
    return where(value != 0, np.copysign(1, value), previous)


def search_rates(is_yaw, direction, cfg: SpiralConfig):
    """(yaw, pitch) rate [rad/s] of a segment (floats or arrays): the segment's axis at its rate, the other 0."""
    return where(is_yaw, direction * cfg.yaw_rate_rad_s, 0.0), where(is_yaw, 0.0, direction * cfg.pitch_rate_rad_s)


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
            self.last_x_sign = int(remembered_sign(self.last_x_sign, xc))
            self.last_y_sign = int(remembered_sign(self.last_y_sign, yc))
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
        yaw, pitch = search_rates(seg.axis == "yaw", seg.direction, self.config)
        cmd.yaw_rate_rad_s, cmd.pitch_rate_rad_s = float(yaw), float(pitch)
        return cmd
