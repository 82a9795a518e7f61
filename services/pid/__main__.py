"""Bus shell of the PID service: TRACKS in, PID_RATE and PID_SPEED out."""
from __future__ import annotations

import argparse

from services.pid.core import PidConfig, PidCore
from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.service import ServiceRunner, bus_from_args, parse_config, run_service, service_parser

NAME = "pid"


def build(bus: Bus, config: PidConfig) -> ServiceRunner:
    core = PidCore(config)
    runner = ServiceRunner(NAME, bus)

    def on_tracks(msg) -> None:
        speed_cmd, rate_cmd = core.step(msg)
        bus.publish(ch.PID_SPEED, speed_cmd)
        bus.publish(ch.PID_RATE, rate_cmd)

    bus.subscribe(ch.TRACKS, on_tracks)
    return runner


def build_parser() -> argparse.ArgumentParser:
    """Every flag of the service: what its create() parses, and what the launcher checks its arguments
    against before it starts anything."""
    return service_parser(NAME, "Forward-speed PID on the target area and yaw/pitch PIDs on the box centre.",
                            PidConfig)


def create(argv=None) -> ServiceRunner:
    parser = build_parser()
    ns, config = parse_config(parser, PidConfig, argv)
    runner = build(bus_from_args(ns), config)
    runner.apply_args(ns)
    return runner


if __name__ == "__main__":
    raise SystemExit(run_service(create))
