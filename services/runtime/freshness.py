"""Frame order and freshness of one frame stream (the camera's or the simulator's frames, TRACKS).

A frame must move forward: its frame_seq and utime both above the newest seen, by no more than a
plausible leap (MAX_LEAP_FRAMES, MAX_LEAP_S); a repeated or one-frame-late frame is refused, while a
frame further behind (utime earlier too) is a restarted source and starts a new time base (without
sender identities a forged old frame can do that too; the genuine stream then takes over again at its
next frame). With
``max_lag_s`` > 0 (realtime), a frame that arrives later than max_lag_s beyond the quickest arrival
seen (wall arrival time minus its utime, which needs no common clock) is stale: a backlog after a
hang, dropped rather than acted on. The quickest arrival is allowed to slip by LAG_SLIP of the wall
time since the previous frame, so a source whose clock runs up to 10% slow is not refused for it,
while a burst of old frames after a hang is (all older than max_lag_s plus 10% of the hang). Each
refusal raises InputError, which the bus counts as dropped.
"""
from __future__ import annotations

import logging

from services.runtime import channels as ch
from services.runtime.errors import InputError

log = logging.getLogger("aquatrack.freshness")
MAX_LEAP_S = 10.0
"""Largest forward jump of utime accepted [s]."""
MAX_LEAP_FRAMES = round(MAX_LEAP_S * ch.FRAME_RATE_HZ)
"""Largest forward jump of frame_seq accepted [frames]: the same 10 s at the frame rate."""
RESTART_FRAMES = 1
"""A frame more than this far behind the newest (utime earlier too) is a restarted source (a simulator
or camera back from a crash starts again near frame 0), not a late or repeated one [frames]."""
LAG_SLIP = 0.1
"""How fast the reference (quickest) arrival lag may grow, per second of wall time [s/s]."""


class FrameOrder:
    def __init__(self, max_lag_s: float = 0.0):
        self.max_lag_s = max_lag_s
        self.last_seq: int | None = None
        self.last_utime = 0
        self.best_lag_s = float("inf")
        self.last_now_s = 0.0

    def check(self, frame_seq: int, utime: int, now_s: float) -> None:
        """Accepts the frame or raises InputError; ``now_s`` is the wall (monotonic) arrival time [s]."""
        if self.last_seq is not None:
            if frame_seq <= self.last_seq or utime <= self.last_utime:
                if frame_seq < self.last_seq - RESTART_FRAMES and utime < self.last_utime:
                    log.warning("frame %d after %d: a restarted source, new time base", frame_seq, self.last_seq)
                    self.last_seq, self.best_lag_s = None, float("inf")
                else:
                    raise InputError(f"frame {frame_seq} (utime {utime}) not newer than frame {self.last_seq} "
                                     f"(utime {self.last_utime})")
            elif (frame_seq - self.last_seq > MAX_LEAP_FRAMES
                  or (utime - self.last_utime) * 1e-6 > MAX_LEAP_S):
                raise InputError(f"frame {frame_seq} (utime {utime}) leaps ahead of frame {self.last_seq} "
                                 f"(utime {self.last_utime}): forged or corrupt time")
        lag = now_s - utime * 1e-6
        slip = LAG_SLIP * max(0.0, now_s - self.last_now_s) if self.last_seq is not None else 0.0
        self.last_seq, self.last_utime, self.last_now_s = frame_seq, utime, now_s
        self.best_lag_s = min(self.best_lag_s + slip, lag)
        if self.max_lag_s > 0 and lag - self.best_lag_s > self.max_lag_s:
            raise InputError(f"frame {frame_seq} arrived {lag - self.best_lag_s:.2f} s late "
                             f"(bound {self.max_lag_s} s): stale")
