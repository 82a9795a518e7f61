"""The robot stack's dry run: a recorded lcm-log stands in for the camera and the depth sensor.

Before the run, ``pick_backend`` reads the log's channels and chooses the detector backend its frames
need (CAMERA_IMAGE: the CNN on images; ORACLE_DETECTIONS: the oracle's detections, as a simulator run
with the oracle backend records), or stops with one line that says why. During the run, ``DryRunMonitor``
measures what reaches the robot: the ROBOT_CMD rate, the latency from a frame's arrival to its
command, and the mux's reasons. A dry run is open loop: the commands move nothing, the recorded frames
come as they were recorded, so its reward is the recorded run's, not a result of this stack.
"""
from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import lcm
import numpy as np

from services.detector import IMAGE_BACKENDS
from services.runtime import channels as ch

FRAME_CHANNELS = {ch.CAMERA_IMAGE: "cnn", ch.ORACLE_DETECTIONS: "oracle"}
"""Channel of the recorded frames -> the backend that reads them."""
SCAN_EVENTS = 5000
"""Events read from the log's start to learn its channels."""


class DryRunError(ValueError):
    """A dry run that cannot work with this log; the message is the one line to print."""


def log_channels(path: Path, max_events: int = SCAN_EVENTS) -> Counter:
    if not Path(path).is_file():
        raise DryRunError(f"dry run: {path}: no such file")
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

    def __init__(self, bus, frame_channel: str):
        self.arrived: dict[int, float] = {}
        self.latencies_ms: list[float] = []
        self.commands = 0
        self.first_cmd = self.last_cmd = None
        self.reasons: Counter = Counter()
        bus.subscribe(frame_channel, self.on_frame)
        bus.subscribe(ch.ROBOT_CMD, self.on_command)
        bus.subscribe(ch.MUX_STATUS, lambda msg: self.reasons.update([msg.reason or "?"]))

    def on_frame(self, msg) -> None:
        self.arrived[msg.frame_seq] = time.monotonic()
        if len(self.arrived) > 500:
            for seq in sorted(self.arrived)[:250]:
                del self.arrived[seq]

    def on_command(self, msg) -> None:
        now = time.monotonic()
        self.commands += 1
        self.first_cmd = now if self.first_cmd is None else self.first_cmd
        self.last_cmd = now
        if msg.frame_seq in self.arrived:
            self.latencies_ms.append(1000 * (now - self.arrived.pop(msg.frame_seq)))

    def summary(self) -> dict:
        span = (self.last_cmd - self.first_cmd) if self.commands > 1 else 0.0
        lat = np.asarray(self.latencies_ms)
        return {"open_loop": True, "robot_cmd_count": self.commands,
                "robot_cmd_hz": (self.commands - 1) / span if span > 0 else 0.0,
                "frame_to_cmd_latency_ms_median": float(np.median(lat)) if len(lat) else None,
                "frame_to_cmd_latency_ms_p99": float(np.percentile(lat, 99)) if len(lat) else None,
                "mux_reasons": dict(self.reasons.most_common(6))}
