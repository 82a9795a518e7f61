"""Reports the message rate of every channel matching a regex, like ``rostopic hz``.

    python -m services.tools.hz [PATTERN] [--window-s 1] [--duration-s 10]

Prints one line per channel per window: rate [Hz], the registry's expected rate, mean size [bytes].
A channel far above its registry rate (more than FAST_FACTOR times) gets a warning: usually a replay
running faster than recorded (lcm-logplayer plays by the log's receive times, and a lockstep run is
recorded faster than real time): pace it by message time with ``python -m services.tools.play LOG``.
"""
from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict

from services.runtime.bus import Bus
from services.runtime.channels import CHANNELS
from services.runtime.cli import OneLineParser

FAST_FACTOR = 3.0
"""A rate above FAST_FACTOR x the registry's is flagged."""


def rate_line(chan: str, rate_hz: float, mean_bytes: float) -> str:
    expected = CHANNELS[chan].rate_hz if chan in CHANNELS else float("nan")
    line = f"{chan:20s} {rate_hz:8.2f} Hz  (expected {expected:g})  {mean_bytes:8.0f} B"
    if expected > 0 and rate_hz > FAST_FACTOR * expected:
        line += (f"  WARNING: {rate_hz / expected:.0f}x its rate: a replay faster than recorded? "
                 f"pace it with python -m services.tools.play")
    return line


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m services.tools.hz", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("pattern", nargs="?", default=".*", help="channel regex (all channels by default)")
    parser.add_argument("--window-s", type=float, default=1.0, help="averaging window [s]")
    parser.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: never)")
    parser.add_argument("--lcm-url", default=None, help="LCM provider URL ($LCM_DEFAULT_URL when not given)")
    ns = parser.parse_args(argv)
    bus = Bus(ns.lcm_url)
    counts: dict[str, int] = defaultdict(int)
    sizes: dict[str, int] = defaultdict(int)

    def on_packet(chan: str, data: bytes) -> None:
        counts[chan] += 1
        sizes[chan] += len(data)

    bus.subscribe_raw(ns.pattern, on_packet)
    start = window_start = time.monotonic()
    try:
        while not ns.duration_s or time.monotonic() - start < ns.duration_s:
            bus.handle(0.05)
            now = time.monotonic()
            if now - window_start >= ns.window_s:
                span = now - window_start
                for chan in sorted(counts):
                    print(rate_line(chan, counts[chan] / span, sizes[chan] / max(1, counts[chan])), flush=True)
                counts.clear()
                sizes.clear()
                window_start = now
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
