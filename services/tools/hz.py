"""Reports the message rate of every channel matching a regex, like ``rostopic hz``.

    python -m services.tools.hz [PATTERN] [--window-s 1] [--duration-s 10]

Prints one line per channel per window: rate [Hz], the registry's expected rate, mean size [bytes].
"""
from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict

from services.runtime.bus import Bus
from services.runtime.channels import CHANNELS


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.tools.hz", description=__doc__.split("\n")[0])
    parser.add_argument("pattern", nargs="?", default=".*", help="channel regex (default: all)")
    parser.add_argument("--window-s", type=float, default=1.0, help="averaging window [s]")
    parser.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (default: never)")
    parser.add_argument("--lcm-url", default=None, help="LCM provider URL (default: $LCM_DEFAULT_URL)")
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
                    expected = CHANNELS[chan].rate_hz if chan in CHANNELS else float("nan")
                    print(f"{chan:20s} {counts[chan] / span:8.2f} Hz  (expected {expected:g})  "
                          f"{sizes[chan] / max(1, counts[chan]):8.0f} B", flush=True)
                counts.clear()
                sizes.clear()
                window_start = now
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
