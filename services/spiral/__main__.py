"""Bus shell of the spiral search: TRACKS in, SPIRAL_RATE out (valid only while the target is lost)."""
from __future__ import annotations

import argparse

from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.service import ServiceRunner, bus_from_args, parse_config, run_service, service_parser
from services.spiral.core import SpiralConfig, SpiralCore

NAME = "spiral"


def build(bus: Bus, config: SpiralConfig) -> ServiceRunner:
    core = SpiralCore(config)
    runner = ServiceRunner(NAME, bus)
    bus.subscribe(ch.TRACKS, lambda msg: bus.publish(ch.SPIRAL_RATE, core.step(msg)))
    return runner


def build_parser() -> argparse.ArgumentParser:
    """Every flag of the service: what its create() parses, and what the launcher checks its arguments
    against before it starts anything."""
    return service_parser(NAME, "Spiral search toward the last-seen side, with doubling segment durations.",
                            SpiralConfig)


def create(argv=None) -> ServiceRunner:
    parser = build_parser()
    ns, config = parse_config(parser, SpiralConfig, argv)
    runner = build(bus_from_args(ns), config)
    runner.apply_args(ns)
    return runner


if __name__ == "__main__":
    raise SystemExit(run_service(create))
