"""An lcm-log read as the converters read it (to_mcap, to_rosbag): every event decoded with its channel's type
(or by its fingerprint on an unregistered channel); a packet of no aquatrack type (LCM's own LCM_SELF_TEST, a
foreign or corrupt packet) counted per channel and skipped; where the log stops being readable recorded."""
from __future__ import annotations

from collections import Counter
from pathlib import Path

import lcm

from services.runtime.channels import CHANNELS, decode_any

KNOWN_FOREIGN = {"LCM_SELF_TEST": "LCM's own multicast self-test"}
"""Channels with packets of no aquatrack type that LCM itself sends, named in the summary line."""


class DecodedLog:
    """Iterates (channel, message, event time [ns]); afterwards ``channels`` (messages per channel),
    ``skipped`` (packets per channel that decode as no aquatrack type), ``readable_to_byte`` and ``log_bytes``
    (equal for an intact log)."""

    def __init__(self, path: Path):
        self.path = path
        self.channels: Counter = Counter()
        self.skipped: Counter = Counter()
        self.readable_to_byte = self.log_bytes = 0

    def __iter__(self):
        log = lcm.EventLog(str(self.path), "r")
        self.log_bytes = log.size()
        try:
            for event in log:
                self.readable_to_byte = log.tell()
                spec = CHANNELS.get(event.channel)
                try:
                    msg = spec.msg_type.decode(event.data) if spec else decode_any(event.data)
                except Exception:  # lcm-gen raises ValueError or struct.error on foreign bytes
                    self.skipped[event.channel] += 1
                    continue
                self.channels[event.channel] += 1
                yield event.channel, msg, int(event.timestamp) * 1000
        finally:
            log.close()

    def summary(self) -> dict:
        return {"channels": dict(self.channels), "skipped": sum(self.skipped.values()),
                "skipped_channels": dict(self.skipped), "readable_to_byte": self.readable_to_byte,
                "log_bytes": self.log_bytes}


def skipped_text(skipped_channels: dict[str, int]) -> str:
    """'6 packets of no aquatrack type skipped (LCM_SELF_TEST: 6, LCM's own multicast self-test)'."""
    total = sum(skipped_channels.values())
    if not total:
        return "no packet skipped"
    parts = [f"{name}: {n}" + (f", {KNOWN_FOREIGN[name]}" if name in KNOWN_FOREIGN else "")
             for name, n in sorted(skipped_channels.items(), key=lambda item: (-item[1], item[0]))]
    return f"{total} packet{'s' if total != 1 else ''} of no aquatrack type skipped ({'; '.join(parts)})"


def unreadable(path: Path, summary: dict) -> str | None:
    """The one line for a file with no readable event at all (not an lcm-log), else None."""
    if summary["readable_to_byte"] == 0 and summary["log_bytes"] > 0:
        return f"{path}: not an lcm-log (no readable event in {summary['log_bytes']} bytes)"
    return None


def damaged(path: Path, summary: dict) -> str | None:
    """The one line for a log that stops being readable before its end, else None."""
    if summary["readable_to_byte"] < summary["log_bytes"]:
        return (f"{path}: unreadable from byte {summary['readable_to_byte']} of {summary['log_bytes']}: converted what "
                "comes before")
    return None
