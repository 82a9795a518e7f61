"""Bus shell of the shield/mux: the only publisher of ROBOT_CMD.

On TRACKS of frame k it waits until every live input it may use has arrived for frame k, or
--input-wait-s of wall time has passed, then decides and publishes ROBOT_CMD and MUX_STATUS. When no
TRACKS come for longer than tracks_timeout_s of wall time it publishes a stop at the frame rate: the robot
never keeps an old command. In lockstep the launcher turns that off (--tracks-timeout-s 0): simulated
time stands still while TRACKS are late, and a wall-time stop would change the run (its rate limiter
starts again from 0) with the machine's load.
"""
from __future__ import annotations

import argparse
import time

from services.mux.core import FRAME_PERIOD_S, MuxConfig, MuxCore
from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.freshness import FrameOrder
from services.runtime.service import ServiceRunner, bus_from_args, parse_config, run_service, service_parser

NAME = "mux"


class MuxShell:
    def __init__(self, bus: Bus, config: MuxConfig, input_wait_s: float, max_frame_lag_s: float = 0.0):
        self.bus, self.core, self.input_wait_s = bus, MuxCore(config), input_wait_s
        self.order = FrameOrder(max_frame_lag_s)
        self.runner = ServiceRunner(NAME, bus)
        self.pending = None
        self.pending_since = 0.0
        self.last_tracks_wall = time.monotonic()
        self.last_tracks_utime = 0
        self.last_stop_wall = 0.0
        for name in MuxCore.INPUTS:
            bus.subscribe(name, lambda msg, name=name: self.on_input(name, msg))
        bus.subscribe(ch.TRACKS, self.on_tracks)
        self.runner.set_poll(self.poll)
        self.runner.add_end_of_input(self.flush)

    def on_input(self, name: str, msg) -> None:
        self.core.submit(name, msg)
        if self.pending is not None and self.core.ready(self.pending):
            self.publish_decision()

    def on_tracks(self, msg) -> None:
        self.order.check(msg.frame_seq, msg.utime, time.monotonic())  # old, repeated, forged or stale: dropped
        if self.pending is not None:
            self.publish_decision()  # a new frame came before the old one completed: decide the old now
        self.pending, self.pending_since = msg, time.monotonic()
        self.last_tracks_wall, self.last_tracks_utime = self.pending_since, msg.utime
        if self.core.ready(msg):
            self.publish_decision()

    def flush(self) -> None:
        """The decision still waiting for a late controller (a replay's last frame): made now."""
        if self.pending is not None:
            self.publish_decision()

    def publish_decision(self) -> None:
        cmd, status = self.core.decide(self.pending)
        self.pending = None
        self.bus.publish(ch.ROBOT_CMD, cmd)
        self.bus.publish(ch.MUX_STATUS, status)

    def poll(self) -> float:
        now = time.monotonic()
        if self.pending is not None:
            if now - self.pending_since >= self.input_wait_s:
                self.publish_decision()
                return 0.0
            return self.pending_since + self.input_wait_s - now
        timeout_s = self.core.config.tracks_timeout_s
        if timeout_s > 0 and now - self.last_tracks_wall > timeout_s and now - self.last_stop_wall >= FRAME_PERIOD_S:
            # message time carries on from the last frame at the wall clock's pace
            cmd, status = self.core.decide_without_tracks(self.last_tracks_utime + int((now - self.last_tracks_wall) * 1e6))
            self.bus.publish(ch.ROBOT_CMD, cmd)
            self.bus.publish(ch.MUX_STATUS, status)
            self.last_stop_wall = now
        return FRAME_PERIOD_S


def build_parser() -> argparse.ArgumentParser:
    """Every flag of the service: what its create() parses, and what the launcher checks its arguments
    against before it starts anything."""
    parser = service_parser(NAME, "Shield/mux: DQN, PID or spiral drives; safety; the only ROBOT_CMD publisher.",
                            MuxConfig)
    parser.add_argument("--input-wait-s", type=float, default=0.03,
                        help="wall time to wait for a frame's controller outputs before deciding without them [s]")
    parser.add_argument("--max-frame-lag-s", type=float, default=0.0,
                        help="drop TRACKS arriving later than this beyond the quickest (realtime); 0: order only [s]")
    return parser


def create(argv=None) -> ServiceRunner:
    parser = build_parser()
    ns, config = parse_config(parser, MuxConfig, argv)
    runner = MuxShell(bus_from_args(ns), config, ns.input_wait_s, ns.max_frame_lag_s).runner
    runner.apply_args(ns)
    return runner


if __name__ == "__main__":
    raise SystemExit(run_service(create))
