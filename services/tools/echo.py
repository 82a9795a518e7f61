"""Prints the decoded messages of a channel, like ``rostopic echo``.

    python -m services.tools.echo TRACKS [--count N] [--lcm-url URL]

Channels outside the registry are decoded by their type fingerprint when it is an aquatrack type.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from services.runtime.bus import Bus
from services.runtime.channels import decode_any
from services.runtime.cli import OneLineParser

_BIG_BYTES = 64


def to_plain(msg):
    """A JSON-ready dict of an lcm-gen message (byte arrays longer than 64 bytes shown by length)."""
    if hasattr(msg, "__slots__"):
        return {name: to_plain(getattr(msg, name)) for name in msg.__slots__}
    if isinstance(msg, (bytes, bytearray)):
        return f"<{len(msg)} bytes>" if len(msg) > _BIG_BYTES else list(msg)
    if isinstance(msg, (list, tuple)):
        return [to_plain(v) for v in msg]
    return msg


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m services.tools.echo", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("channel", help="channel name or regex")
    parser.add_argument("--count", type=int, default=0, help="stop after N messages (0: run until Ctrl-C)")
    parser.add_argument("--timeout-s", type=float, default=0.0, help="give up after this long (0: never)")
    parser.add_argument("--lcm-url", default=None, help="LCM provider URL ($LCM_DEFAULT_URL when not given)")
    ns = parser.parse_args(argv)
    bus = Bus(ns.lcm_url)
    seen = 0

    def on_packet(chan: str, data: bytes) -> None:
        nonlocal seen
        try:
            msg = decode_any(data)
        except Exception as exc:
            print(json.dumps({"channel": chan, "error": str(exc), "bytes": len(data)}), flush=True)
        else:
            print(json.dumps({"channel": chan, "type": type(msg).__name__, "msg": to_plain(msg)}), flush=True)
        seen += 1

    bus.subscribe_raw(ns.channel, on_packet)
    deadline = time.monotonic() + ns.timeout_s if ns.timeout_s > 0 else None
    try:
        while not ns.count or seen < ns.count:
            bus.handle(0.1)
            if deadline is not None and time.monotonic() > deadline:
                return 1
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
