"""Bus shell of the PID service: TRACKS in, PID_RATE and PID_SPEED out."""
from __future__ import annotations

from services.pid.core import PidConfig, PidCore
from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.service import ServiceRunner, parse_config, service_parser

NAME = "pid"


def build(bus: Bus, config: PidConfig) -> ServiceRunner:
    core = PidCore(config)
    runner = ServiceRunner(NAME, bus)

    def on_tracks(msg) -> None:
        speed_cmd, rate_cmd = core.step(msg, msg.utime * 1e-6)
        bus.publish(ch.PID_SPEED, speed_cmd)
        bus.publish(ch.PID_RATE, rate_cmd)

    bus.subscribe(ch.TRACKS, on_tracks)
    return runner


def main(argv=None) -> int:
    parser = service_parser(NAME, "Forward-speed PID on the target area and yaw/pitch PIDs on the box centre.",
                            PidConfig)
    ns, config = parse_config(parser, PidConfig, argv)
    return build(Bus(ns.lcm_url), config).run(ns.duration_s)


if __name__ == "__main__":
    raise SystemExit(main())
