"""The robot stack's dry run: a recorded lcm-log stands in for the camera and the depth sensor.

Before the run, ``pick_backend`` reads the log's channels and chooses the detector backend its frames
need (CAMERA_IMAGE: the CNN on images; ORACLE_DETECTIONS: the oracle's detections, as a simulator run
with the oracle backend records), or stops with one line that says why; ``scan_log`` finds where a log
is damaged and what is lost past that point. The player waits for each frame's ROBOT_CMD (bounded), so
the stack keeps up at any speed. ``DryRunMonitor`` measures what reaches the robot: frames played of
frames in the log, frames without a command, the ROBOT_CMD rate, the frame-to-command latency, the
real-time factor and the mux's reasons. A dry run is open loop: the commands move nothing, the recorded
frames come as they were recorded, so its reward is the recorded run's, not a result of this stack.
"""
from __future__ import annotations

import json
import struct
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import lcm
import numpy as np

from services.detector import IMAGE_BACKENDS
from services.runtime import channels as ch
from services.runtime.cli import missing_file

FRAME_CHANNELS = {ch.CAMERA_IMAGE: "cnn", ch.ORACLE_DETECTIONS: "oracle"}
"""Channel of the recorded frames -> the backend that reads them."""
SCAN_EVENTS = 5000
"""Events read from the log's start to learn its channels."""


class DryRunError(ValueError):
    """A dry run that cannot work with this log; the message is the one line to print."""


def log_channels(path: Path, max_events: int = SCAN_EVENTS) -> Counter:
    if missing_file(path):
        raise DryRunError(f"dry run: {missing_file(path)}")
    counts: Counter = Counter()
    try:
        log = lcm.EventLog(str(path), "r")
        for k, event in enumerate(log):
            counts[event.channel] += 1
            if k + 1 >= max_events:
                break
        log.close()
    except (OSError, ValueError) as exc:
        raise DryRunError(f"dry run: {path}: not a readable lcm-log ({exc})") from exc
    return counts


LOG_SYNC = struct.pack(">I", 0xEDA1DA01)
"""The sync word that starts every event of an lcm-log (LCM's eventlog format)."""
LOG_HEADER = struct.Struct(">IqqII")
"""sync, event number, timestamp [us], channel length, data length."""


@dataclass
class LogScan:
    """A whole log read through: the events LCM reads, and past a damaged spot what is still there."""

    size: int
    readable: Counter = field(default_factory=Counter)
    """Events per channel LCM reads, from the start to the first damage (or the end)."""
    damage_offset: int | None = None
    """Byte offset at which LCM stops reading (None: the whole file reads)."""
    lost: Counter = field(default_factory=Counter)
    """Events per channel found past the damage by their sync words: recorded, but not played."""

    def damage(self, frame_channel: str) -> str | None:
        if self.damage_offset is None:
            return None
        if not self.lost:
            return (f"unreadable from byte {self.damage_offset} of {self.size}: its last event is cut off (a "
                    f"truncated log: frames past it are lost, how many the log cannot tell)")
        return (f"unreadable from byte {self.damage_offset} of {self.size}: {self.lost[frame_channel]} "
                f"{frame_channel} frames past it are lost ({sum(self.lost.values())} events)")


def events_after(data: bytes, start: int) -> Counter:
    """Channels of the well-formed events found from ``start`` on by their sync words: a header whose event ends
    before the next sync word (or at the end of the file). The event at ``start`` itself counts when well formed:
    LCM's reader also refuses an intact event whose next header is garbled ("Invalid header after log data"), so
    where it stops may be a whole event, then lost. A garbled length that would reach past the next sync word
    is not followed (unless another event starts right where it ends), so it cannot hide the events behind it."""
    counts: Counter = Counter()
    pos = data.find(LOG_SYNC, start)
    while pos >= 0 and pos + LOG_HEADER.size <= len(data):
        _, _, _, chan_len, data_len = LOG_HEADER.unpack_from(data, pos)
        end = pos + LOG_HEADER.size + chan_len + data_len
        following = data.find(LOG_SYNC, pos + 1)
        fits = end <= (len(data) if following < 0 else following)
        chained = end == len(data) or data.startswith(LOG_SYNC, end)  # a sync word inside its data: still whole
        if 0 < chan_len < 256 and end <= len(data) and (fits or chained):
            counts[data[pos + LOG_HEADER.size:pos + LOG_HEADER.size + chan_len].decode("ascii", "replace")] += 1
            pos = data.find(LOG_SYNC, end)
        else:
            pos = following
    return counts


def scan_log(path: Path) -> LogScan:
    """Reads the whole log as the player will; where LCM stops before the end, the rest is searched
    for events (what is lost)."""
    log = lcm.EventLog(str(path), "r")
    scan = LogScan(size=log.size())
    reached = 0  # the end of the last whole event: a partial or garbled one after it ends LCM's reading
    try:
        for event in log:
            scan.readable[event.channel] += 1
            reached = log.tell()
    except (OSError, ValueError):
        pass
    log.close()
    if reached < scan.size:
        scan.damage_offset = reached
        scan.lost = events_after(Path(path).read_bytes(), reached)
    return scan


def pick_backend(path: Path, requested: str | None) -> tuple[str, str]:
    """(backend, frame channel) for the log, or DryRunError with the reason."""
    counts = log_channels(path)
    present = [c for c in FRAME_CHANNELS if counts.get(c)]
    if not present:
        raise DryRunError(f"dry run: {path} has no camera frames (CAMERA_IMAGE) and no oracle detections "
                          f"(ORACLE_DETECTIONS) to replay; its channels: {', '.join(sorted(counts)) or 'none'}")
    if requested is None:
        frame = present[0]
        return FRAME_CHANNELS[frame], frame
    frame = ch.CAMERA_IMAGE if requested in IMAGE_BACKENDS else ch.ORACLE_DETECTIONS
    if frame not in present:
        hint = ("it was recorded with the oracle backend (detections, no images): use --backend oracle"
                if frame == ch.CAMERA_IMAGE else "it holds camera images: use --backend cnn")
        raise DryRunError(f"dry run: --backend {requested} needs {frame}, which {path} does not have; {hint}")
    return requested, frame


class DryRunMonitor:
    """Counts what the replayed stack sends the robot (wall clock: the stack's own timing)."""

    def __init__(self, bus, frame_channel: str, log_path: Path, scan: LogScan, bag_inputs: dict | None = None):
        self.frame_channel, self.log_path, self.scan, self.bag_inputs = frame_channel, log_path, scan, bag_inputs
        self.frames_in_log = self.scan.readable[frame_channel] + self.scan.lost[frame_channel]
        self.arrived: dict[int, float] = {}
        self.latencies_ms: list[float] = []
        self.commands = self.frames_seen = self.frames_answered = 0
        self.first_cmd = self.last_cmd = None
        self.frame_span: list[tuple[float, int]] = []
        """(monotonic time, utime) of the first and the latest frame seen."""
        self.reasons: Counter = Counter()
        self.player_result: dict | None = None
        bus.subscribe(frame_channel, self.on_frame)
        bus.subscribe(ch.ROBOT_CMD, self.on_command)
        bus.subscribe(ch.MUX_STATUS, lambda msg: self.reasons.update([msg.reason or "?"]))

    def player_command(self, url: str, speed: float) -> list[str]:
        return [sys.executable, "-m", "services.tools.play", str(self.log_path), "--lcm-url", url, "--channels",
                f"^({self.frame_channel}|{ch.DEPTH}|{ch.ROBOT_STATE})$", "--speed", str(speed), "--answer", ch.ROBOT_CMD,
                "--json"]

    def take_player_output(self, text: str | None) -> None:
        lines = [line for line in (text or "").splitlines() if line.startswith("{")]
        self.player_result = json.loads(lines[-1]) if lines else None

    def on_frame(self, msg) -> None:
        now = time.monotonic()
        self.frames_seen += 1
        self.frame_span[1:] = [(now, msg.utime)]
        if len(self.frame_span) == 1:
            self.frame_span.append((now, msg.utime))
        self.arrived[msg.frame_seq] = now
        if len(self.arrived) > 500:
            for seq in sorted(self.arrived)[:250]:
                del self.arrived[seq]

    def on_command(self, msg) -> None:
        now = time.monotonic()
        self.commands += 1
        self.first_cmd = now if self.first_cmd is None else self.first_cmd
        self.last_cmd = now
        if msg.frame_seq in self.arrived:
            self.frames_answered += 1
            self.latencies_ms.append(1000 * (now - self.arrived.pop(msg.frame_seq)))

    def rates(self) -> tuple[float, float]:
        """(frames per wall second, real-time factor: message time per wall time) of the frames seen."""
        if len(self.frame_span) < 2 or self.frame_span[1][0] <= self.frame_span[0][0]:
            return 0.0, 0.0
        (w0, u0), (w1, u1) = self.frame_span
        return (self.frames_seen - 1) / (w1 - w0), (u1 - u0) * 1e-6 / (w1 - w0)

    def rate_line(self) -> str:
        fps, rtf = self.rates()
        return f"{fps:.1f} frames/s x{rtf:.1f} real time"

    def summary(self) -> dict:
        span = (self.last_cmd - self.first_cmd) if self.commands > 1 else 0.0
        lat = np.asarray(self.latencies_ms)
        fps, rtf = self.rates()
        return {"open_loop": True, "log": str(self.log_path), "frames_in_log": self.frames_in_log,
                "frames_played": (self.player_result or {}).get("frames", self.frames_seen),
                "frames_seen": self.frames_seen, "frames_unanswered": self.frames_seen - self.frames_answered,
                "log_damage": self.scan.damage(self.frame_channel), "frames_lost_to_damage": self.scan.lost[self.frame_channel],
                "frames_per_s": fps, "real_time_factor": rtf, "robot_cmd_count": self.commands,
                "robot_cmd_hz": (self.commands - 1) / span if span > 0 else 0.0,
                "frame_to_cmd_latency_ms_median": float(np.median(lat)) if len(lat) else None,
                "frame_to_cmd_latency_ms_p99": float(np.percentile(lat, 99)) if len(lat) else None,
                "mux_reasons": dict(self.reasons.most_common(6)), "ros2_bag": self.bag_inputs}


def dry_run_verdict(d: dict, accept_damaged_log: bool) -> list[str]:
    """What makes a finished dry run a failure (exit 1): frames of the log not played, frames the stack
    did not answer, a damaged log the user did not accept."""
    problems = []
    if d["log_damage"] and not accept_damaged_log:
        problems.append(f"dry run: {d['log']} {d['log_damage']} (--accept-damaged-log to accept)")
    readable = d["frames_in_log"] - d["frames_lost_to_damage"]
    if d["frames_played"] < readable:
        problems.append(f"dry run: played {d['frames_played']} of the {readable} readable frames of the log")
    if d["frames_unanswered"]:
        problems.append(f"dry run: {d['frames_unanswered']} of {d['frames_seen']} frames got no ROBOT_CMD")
    return problems
