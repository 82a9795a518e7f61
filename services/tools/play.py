"""Replays an lcm-log onto the bus paced by the messages' own time (their utime), not by the log's
receive times as lcm-logplayer does, so a log recorded in lockstep (often many times faster than real
time) replays at the simulated rate: 25 frames per second of simulated time.

    python -m services.tools.play runs/<run>/run.lcmlog [--channels '^(CAMERA_IMAGE|DEPTH)$'] [--speed 1]

Every aquatrack type carries ``utime`` first, so it is the int64 right after the 8-byte type hash.
``--speed 2`` plays twice as fast, ``--speed 0`` as fast as possible; ``--pace log`` uses the log's
receive times instead (what lcm-logplayer does). Time that goes backwards in the log plays at once.
``--answer ROBOT_CMD`` waits after each frame (a message with ``frame_seq``) until a message on that
channel answers it (bounded by ``--answer-timeout-s``), so a stack under test keeps up at any speed.
Prints one line at the end (``--json``: a JSON object): events and frames played, frames answered,
span of message time, wall time, and where the log stopped being readable.
"""
from __future__ import annotations

import argparse
import json
import re
import struct
import sys
import time
from pathlib import Path

import lcm

from services.runtime import channels as ch
from services.runtime.cli import OneLineParser, missing_file


def message_utime(data: bytes) -> int | None:
    """The utime field of an aquatrack message [us], or None for a packet too short to hold one."""
    return struct.unpack_from(">q", data, 8)[0] if len(data) >= 16 else None


class Answers:
    """The latest frame_seq answered on a channel (a message there carrying the frame's frame_seq)."""

    def __init__(self, bus: lcm.LCM, channel: str):
        self.bus, self.latest = bus, -1
        msg_type = ch.CHANNELS[channel].msg_type
        bus.subscribe(channel, lambda _c, data: self.on_answer(msg_type, data))

    def on_answer(self, msg_type, data: bytes) -> None:
        try:
            self.latest = max(self.latest, msg_type.decode(data).frame_seq)
        except (ValueError, KeyError):
            pass

    def wait(self, frame_seq: int, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while self.latest < frame_seq:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.bus.handle_timeout(max(1, int(left * 1000)))
        return True


def frame_seq_of(channel: str, data: bytes) -> int | None:
    """The frame_seq of a frame message (a registry type that has one), else None."""
    known = ch.CHANNELS.get(channel)
    if known is None or "frame_seq" not in getattr(known.msg_type, "__slots__", ()):
        return None
    try:
        return known.msg_type.decode(data).frame_seq
    except (ValueError, KeyError):
        return None


def play(log_path: Path, url: str | None, channels: str, speed: float, pace: str, answer: str | None = None,
         answer_timeout_s: float = 1.0) -> dict:
    log = lcm.EventLog(str(log_path), "r")
    bus = lcm.LCM(url) if url else lcm.LCM()
    answers = Answers(bus, answer) if answer else None
    pattern = re.compile(channels)
    played = frames = answered = 0
    first_t = last_t = None
    wall0 = time.monotonic()
    reached = 0  # the end of the last whole event: past it the log is damaged (or cut off)
    try:
        for event in log:
            reached = log.tell()
            if not pattern.fullmatch(event.channel) and not pattern.match(event.channel):
                continue
            t = event.timestamp if pace == "log" else message_utime(event.data)
            if t is not None:
                if first_t is None:
                    first_t = t
                if speed > 0:
                    wait = wall0 + (t - first_t) * 1e-6 / speed - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                last_t = t if last_t is None else max(last_t, t)
            bus.publish(event.channel, event.data)
            played += 1
            seq = frame_seq_of(event.channel, event.data) if answers else None
            if seq is not None:
                frames += 1
                answered += answers.wait(seq, answer_timeout_s)
    except (OSError, ValueError):
        pass  # a damaged event: the rest cannot be read; reported as the offset reached
    size = log.size()
    log.close()
    return {"events": played, "frames": frames, "answered": answered,
            "message_time_s": ((last_t or 0) - (first_t or 0)) * 1e-6, "wall_s": time.monotonic() - wall0,
            "readable_to_byte": reached, "log_bytes": size}


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m services.tools.play", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("log", type=Path, help="an lcm-log file")
    parser.add_argument("--channels", default=".*", help="regex of the channels to play")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed: 1 real time, 0 as fast as possible")
    parser.add_argument("--pace", choices=("message", "log"), default="message",
                        help="message: by each message's utime; log: by the log's receive times")
    parser.add_argument("--lcm-url", default=None, help="LCM provider URL ($LCM_DEFAULT_URL when not given)")
    parser.add_argument("--answer", default=None, metavar="CHANNEL",
                        help="after each frame, wait until a message on CHANNEL (e.g. ROBOT_CMD) carries its frame_seq")
    parser.add_argument("--answer-timeout-s", type=float, default=1.0, help="longest wait for an answer [s]")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    ns = parser.parse_args(argv)
    if missing_file(ns.log):
        print(f"play: {missing_file(ns.log)}", file=sys.stderr)
        return 2
    if ns.answer is not None and ns.answer not in ch.CHANNELS:
        print(f"play: --answer {ns.answer}: not a channel of the registry", file=sys.stderr)
        return 2
    try:
        out = play(ns.log, ns.lcm_url, ns.channels, ns.speed, ns.pace, ns.answer, ns.answer_timeout_s)
    except (OSError, ValueError) as exc:
        print(f"play: {ns.log}: not a readable lcm-log ({exc})", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
    if ns.json:
        print(json.dumps(out), flush=True)
        return 0
    if out["readable_to_byte"] == 0 and out["log_bytes"] > 0:
        print(f"play: {ns.log}: not an lcm-log (no readable event in {out['log_bytes']} bytes)", file=sys.stderr)
        return 2
    damaged = (f"; unreadable from byte {out['readable_to_byte']} of {out['log_bytes']}"
               if out["readable_to_byte"] < out["log_bytes"] else "")
    answered = f", {out['answered']} of {out['frames']} frames answered on {ns.answer}" if ns.answer else ""
    print(f"played {out['events']} events{answered}, {out['message_time_s']:.1f} s of message time in "
          f"{out['wall_s']:.1f} s{damaged}")
    return 1 if damaged else 0


if __name__ == "__main__":
    sys.exit(main())
