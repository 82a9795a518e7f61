"""The simulator on the bus, exactly where the robot would be.

Subscribes ROBOT_CMD and SIM_CONTROL; publishes CAMERA_IMAGE (render mode) or ORACLE_DETECTIONS
(oracle mode), ROBOT_STATE, DEPTH and SIM_TICK each frame. Clocks:
- lockstep: publish frame k, wait for the ROBOT_CMD whose frame_seq is k (or --lockstep-timeout-s of
  wall time, counted in SIM_TICK.lockstep_timeouts), apply it, step one control period: runs as fast as
  the pipeline and repeats exactly under a seed;
- realtime: frames at the camera rate against the wall clock; the latest command arriving during a
  period is applied when it arrives and acts from the next frame boundary on.
Either way the command enters the actuation delay line at the time of its frame (lockstep) or of its
arrival (realtime), then acts after the configured transport delay and lag.
"""
from __future__ import annotations

import argparse
import logging
import time
import typing

import aquatrack
from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.errors import InputError
from services.runtime.service import ServiceRunner, bus_from_args, parse_config, run_service, service_parser
from services.sim import CLOCKS
from sim.core import SimCore, WorldParams

NAME = "sim"
log = logging.getLogger("aquatrack.sim")
WORLD_GROUPS = typing.get_type_hints(WorldParams)
"""The world's parameter groups by name (sim, swimmer, water, camera, diver, oracle): a config class each."""


class SimShell:
    def __init__(self, bus: Bus, world: WorldParams, clock: str, lockstep_timeout_s: float, max_frames: int):
        if clock not in CLOCKS:
            raise ValueError(f"unknown clock {clock!r}; valid: {', '.join(CLOCKS)}")
        self.bus, self.clock = bus, clock
        self.core = SimCore(world)
        self.lockstep_timeout_s = lockstep_timeout_s
        self.max_frames = max_frames
        self.runner = ServiceRunner(NAME, bus)
        self.lockstep_timeouts = 0
        self.conflict_stops = 0
        """Frames that executed a stop because ROBOT_CMD came from two senders."""
        self.frames_published = 0
        self._awaiting_since: float | None = None
        self._next_frame_wall: float | None = None
        self._wall_start = time.monotonic()
        self._sim_start_utime = self.core.utime
        bus.subscribe(ch.ROBOT_CMD, self.on_command)
        bus.subscribe(ch.SIM_CONTROL, self.on_control)
        self.runner.set_poll(self.poll)

    def on_command(self, cmd: aquatrack.robot_cmd_t) -> None:
        if self.runner.bus.conflicted(ch.ROBOT_CMD):
            # two sources of ROBOT_CMD within the takeover time: the robot stops rather than follow either
            stop = aquatrack.robot_cmd_t()
            stop.utime, stop.frame_seq, stop.source = cmd.utime, cmd.frame_seq, aquatrack.mux_status_t.SOURCE_STOP
            cmd = stop
            self.conflict_stops += 1
            if self.conflict_stops % round(ch.FRAME_RATE_HZ) == 1:  # the first, then once a second
                log.warning("ROBOT_CMD from two senders: frame %d executes a stop (%d so far)", cmd.frame_seq,
                            self.conflict_stops)
        if self.clock == "lockstep" and cmd.frame_seq > self.core.frame_seq:
            raise InputError(f"command for future frame {cmd.frame_seq} (now {self.core.frame_seq})")
        if not self.core.apply_command(cmd):
            raise InputError("robot command with non-finite values rejected")
        if self.clock == "lockstep" and cmd.frame_seq == self.core.frame_seq and self._awaiting_since is not None:
            self._step()

    def on_control(self, msg: aquatrack.sim_control_t) -> None:
        c = aquatrack.sim_control_t
        try:
            if msg.command == c.COMMAND_RESET:
                self.core.reset(msg.seed, msg.scenario or None)
                self._awaiting_since = None
            elif msg.command == c.COMMAND_SET_SCENARIO:
                self.core.reset(self.core.seed, msg.scenario)
                self._awaiting_since = None
            elif msg.command == c.COMMAND_SET_FAULTS:
                self.core.set_faults(msg.flipper_faulty)
            elif msg.command == c.COMMAND_SET_PARAM:
                self.core.set_param(msg.param_name, msg.param_value)
            elif msg.command == c.COMMAND_STOP:
                self.runner.stop()
            else:
                raise InputError(f"unknown sim_control command {msg.command}")
        except (KeyError, ValueError) as exc:
            raise InputError(str(exc)) from exc
        log.info("sim control %d applied (scenario %s, seed %d)", msg.command, self.core.scenario, self.core.seed)

    def _publish_frame(self) -> None:
        outputs = self.core.outputs()
        tick = outputs[ch.SIM_TICK]
        tick.clock = (aquatrack.sim_tick_t.CLOCK_LOCKSTEP if self.clock == "lockstep"
                      else aquatrack.sim_tick_t.CLOCK_REALTIME)
        wall = time.monotonic() - self._wall_start
        tick.real_time_factor = (self.core.utime - self._sim_start_utime) * 1e-6 / wall if wall > 0 else 0.0
        tick.lockstep_timeouts = self.lockstep_timeouts
        tick.rejected_commands = self.core.swimmer.rejected_commands
        for name, msg in outputs.items():  # the frame (image / detections) first, the tick last
            self.bus.publish(name, msg)
        self.frames_published += 1

    def _step(self) -> None:
        self._awaiting_since = None
        self.core.advance()

    def poll(self) -> float:
        if self.max_frames and self.frames_published >= self.max_frames and self._awaiting_since is None:
            self.runner.stop()
            return 0.0
        now = time.monotonic()
        if self.clock == "lockstep":
            if self._awaiting_since is None:
                self._publish_frame()
                self._awaiting_since = now
                return 0.0
            if now - self._awaiting_since > self.lockstep_timeout_s:
                self.lockstep_timeouts += 1
                log.warning("lockstep: no command for frame %d within %.2f s", self.core.frame_seq,
                            self.lockstep_timeout_s)
                self._step()
            return 0.0 if self._awaiting_since is None else self.lockstep_timeout_s
        period = 1.0 / self.core.swimmer.control_rate_hz
        if self._next_frame_wall is None:
            self._next_frame_wall = now
        if now >= self._next_frame_wall:
            if self.frames_published:
                self.core.advance()
            self._publish_frame()
            self._next_frame_wall += period
            if now - self._next_frame_wall > 5 * period:  # fell far behind: do not try to catch up
                self._next_frame_wall = now + period
        return max(0.0, self._next_frame_wall - time.monotonic())


def build_parser() -> argparse.ArgumentParser:
    """Every flag of the service: what its create() parses, and what the launcher checks its arguments
    against before it starts anything."""
    parser = service_parser(NAME, "PyBullet Aqua-class swimmer, diver and camera on the bus.",
                            tuple(WORLD_GROUPS.values()))
    parser.add_argument("--clock", default=CLOCKS[0], choices=CLOCKS, help="clock mode")
    parser.add_argument("--lockstep-timeout-s", type=float, default=1.0,
                        help="lockstep: wall time to wait for the command of a frame [s]")
    parser.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0: never)")
    return parser


def create(argv=None) -> ServiceRunner:
    parser = build_parser()
    ns, configs = parse_config(parser, tuple(WORLD_GROUPS.values()), argv)
    world = WorldParams(**dict(zip(WORLD_GROUPS, configs)))
    if world.camera.rate_hz != ch.FRAME_RATE_HZ:  # the mux's rate limits and every rate check assume it
        parser.error(f"--rate-hz {world.camera.rate_hz:g}: the bus registry's frame rate is {ch.FRAME_RATE_HZ:g} Hz")
    shell = SimShell(bus_from_args(ns), world, ns.clock, ns.lockstep_timeout_s, ns.max_frames)
    shell.runner.add_shutdown(shell.core.close)
    shell.runner.apply_args(ns)
    return shell.runner


if __name__ == "__main__":
    raise SystemExit(run_service(create))
