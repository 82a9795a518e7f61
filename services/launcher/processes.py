"""The one declarative list of processes (openpilot's process_config): what the launcher starts, what
each service reads and writes by variant (the detector's backend, the simulator's mode), what makes it
publish, and its arguments for a launcher run. The launcher, the replay harness, the process tests (a
garbage flood on every input of every variant) and the README read it; nothing restates it."""
from __future__ import annotations

import argparse
import dataclasses
import typing
from collections.abc import Callable
from dataclasses import dataclass

from services.detector import IMAGE_BACKENDS
from services.dqn.reward import RewardConfig
from services.launcher.stack import resolve_policy
from services.mux.core import MuxConfig, MuxCore
from services.runtime import channels as ch
from services.runtime.cli import OneLineParser
from services.runtime.config import at_least
from sim.params import FLIPPERS, CameraParams, SwimmerParams


@dataclass(frozen=True)
class Shortcut:
    """A service setting the launcher offers as a flag of its own: the same flag, type, valid values and
    doc as the service's config field, no default of its own (not given: the service's own applies), and
    passed to that service only when given. Any other service flag: --extra SERVICE:--flag=value."""

    service: str
    config: type
    field: str

    @property
    def flag(self) -> str:
        return "--" + self.field.replace("_", "-")


SHORTCUTS = (Shortcut("sim", SwimmerParams, "hydro"), Shortcut("sim", SwimmerParams, "autopilot"),
             Shortcut("sim", SwimmerParams, "angular_damping_scale"),
             Shortcut("sim", SwimmerParams, "buoyancy_coef"), Shortcut("sim", CameraParams, "fog_region"),
             Shortcut("dqn", RewardConfig, "confidence_weight"), Shortcut("mux", MuxConfig, "outer_margin_start"),
             Shortcut("mux", MuxConfig, "outer_margin_decay_frames"))
"""The service settings the launcher names itself (experiments vary them)."""


def add_shortcuts(parser: argparse.ArgumentParser) -> None:
    for s in SHORTCUTS:
        f = next(f for f in dataclasses.fields(s.config) if f.name == s.field)
        kind, minimum = typing.get_type_hints(s.config)[s.field], f.metadata.get("minimum")
        parser.add_argument(s.flag, type=kind if minimum is None else at_least(kind, minimum), default=argparse.SUPPRESS,
                            choices=f.metadata.get("choices"),
                            help=(f"{s.service}: {f.metadata['doc']} (default: the {s.service}'s own, "
                                  f"{f.default})").replace("%", "%%"))


def shortcut_args(ns: argparse.Namespace, service: str) -> list[str]:
    """The shortcut flags the user gave for this service."""
    return [part for s in SHORTCUTS if s.service == service and hasattr(ns, s.field)
            for part in (s.flag, str(getattr(ns, s.field)))]


@dataclass(frozen=True)
class Variant:
    """One way to run a process: the flags that select it and the channels it then reads and writes."""

    args: tuple[str, ...]
    """Flags selecting this variant; alone, they run the service (tests, one-service debugging)."""
    inputs: tuple[str, ...]
    """Channels it subscribes to."""
    outputs: tuple[str, ...]
    """Channels it publishes (besides HEARTBEAT)."""
    trigger: str | None
    """Input channel each message of which makes one message on every output (None: own clock)."""
    also_selected_by: tuple[tuple[str, str], ...] = ()
    """Other (flag, value) pairs that select this variant (the image backends besides the one in args)."""

    def selected_by(self) -> set[tuple[str, str]]:
        return set(zip(self.args[::2], self.args[1::2])) | set(self.also_selected_by)


@dataclass(frozen=True)
class Process:
    name: str
    """Service name; runs as ``python -m <module>``."""
    module: str
    """Python module to run."""
    variants: tuple[Variant, ...]
    """Its variants; the first is the one its defaults select."""
    launch_args: Callable[[argparse.Namespace], list[str]]
    """Its arguments for a launcher run, from the launcher's namespace (the stack profile)."""
    sim: bool = True
    """Started by deploy/start-sim.sh."""
    robot: bool = True
    """Started by deploy/start-robot.sh."""
    asked: str | None = None
    """Started only when the launcher's flag of this name (a bool in its namespace) is set."""
    keyless: bool = False
    """Never given the bus key (it cannot sign: the ROS 2 bridge)."""

    def variant(self, args: list[str] | tuple[str, ...]) -> Variant:
        """The variant that the last selecting flag in these arguments picks (``--flag value`` or
        ``--flag=value``), else the first (the defaults')."""
        tokens = [part for arg in args for part in (arg.split("=", 1) if arg.startswith("--") else [arg])]
        chosen = self.variants[0]
        for pair in zip(tokens, tokens[1:]):
            chosen = next((v for v in self.variants if pair in v.selected_by()), chosen)
        return chosen


def frame_lag_s(ns: argparse.Namespace) -> float:
    """Frames older than this are stale where time is real (the robot, the realtime simulator); lockstep
    and dry runs (replays) keep only the order checks [s]."""
    return 0.2 if (ns.clock == "realtime" or ns.target == "robot") and ns.replay is None else 0.0


def sim_args(ns: argparse.Namespace) -> list[str]:
    faulty = ["true" if f in ns.faulty_flipper else "false" for f in FLIPPERS]
    return ["--clock", ns.clock, "--max-frames", str(ns.frames), "--scenario", ns.scenario, "--seed", str(ns.seed),
            "--mode", "oracle" if ns.backend == "oracle" else "render", "--flipper-faulty", *faulty]


def detector_args(ns: argparse.Namespace) -> list[str]:
    return ["--backend", ns.backend, "--max-frame-lag-s", str(frame_lag_s(ns))]


def pid_args(ns: argparse.Namespace) -> list[str]:
    return ["--random-setpoints", str(ns.random_setpoints).lower(), "--seed", str(ns.seed)]


def dqn_args(ns: argparse.Namespace) -> list[str]:
    policy = resolve_policy(ns)
    return (["--history", str(ns.history), "--training", ns.training, "--seed", str(ns.seed)]
            + ([("--onnx" if policy.suffix == ".onnx" else "--checkpoint"), str(policy)] if policy else [])
            + (["--save-path", str(ns.save_policy)] if ns.save_policy else [])
            + (["--tensorboard-dir", str(ns.report_dir / "tensorboard")] if ns.tensorboard else []))


def mux_args(ns: argparse.Namespace) -> list[str]:
    # the lockstep simulator: simulated time stands still until each frame's command
    sim_waits = ns.target == "sim" and ns.clock == "lockstep" and ns.replay is None
    return (["--mode", ns.mode, "--seed", str(ns.seed),
             # lockstep: wait for every live controller (a dead one is skipped after 3 misses), so a loaded
             # machine slows the run instead of changing it; realtime: the mux's default, a frame's budget
             *(["--input-wait-s", "0.5"] if ns.clock == "lockstep" else []), "--max-frame-lag-s", str(frame_lag_s(ns))]
            # no wall-time stops while simulated time waits for late TRACKS (they would reset the rate
            # limiter at moments set by the machine's load)
            + (["--tracks-timeout-s", "0"] if sim_waits else []))


def bridge_args(ns: argparse.Namespace) -> list[str]:
    return ["--ros-in", "true"] if ns.ros2_in else []


PROCESSES: tuple[Process, ...] = (
    Process("camera", "services.camera", (Variant((), (), (ch.CAMERA_IMAGE,), None),),
            lambda ns: [] if ns.camera_source is None else ["--source", ns.camera_source], sim=False),
    Process("sim", "services.sim", (
        Variant(("--mode", "oracle"), (ch.ROBOT_CMD, ch.SIM_CONTROL),
                (ch.ORACLE_DETECTIONS, ch.ROBOT_STATE, ch.DEPTH, ch.SIM_TICK), None),
        Variant(("--mode", "render"), (ch.ROBOT_CMD, ch.SIM_CONTROL),
                (ch.CAMERA_IMAGE, ch.ROBOT_STATE, ch.DEPTH, ch.SIM_TICK), None)),
            sim_args, robot=False),
    Process("detector", "services.detector", (
        Variant(("--backend", "oracle"), (ch.ORACLE_DETECTIONS,), (ch.DETECTIONS, ch.TRACKS), ch.ORACLE_DETECTIONS),
        # every image backend reads the same channel; the tests run color (it needs no model file)
        Variant(("--backend", "color"), (ch.CAMERA_IMAGE,), (ch.DETECTIONS, ch.TRACKS), ch.CAMERA_IMAGE,
                also_selected_by=tuple(("--backend", b) for b in IMAGE_BACKENDS if b != "color"))),
            detector_args),
    Process("pid", "services.pid", (Variant((), (ch.TRACKS,), (ch.PID_RATE, ch.PID_SPEED), ch.TRACKS),), pid_args),
    Process("dqn", "services.dqn", (Variant((), (ch.TRACKS, ch.PID_SPEED, ch.ROBOT_CMD, ch.PID_RATE),
                                            (ch.DQN_RATE, ch.LEARNER_STATS),
                                            ch.TRACKS),), dqn_args),
    Process("spiral", "services.spiral", (Variant((), (ch.TRACKS,), (ch.SPIRAL_RATE,), ch.TRACKS),),
            lambda ns: []),
    Process("mux", "services.mux", (Variant((), (ch.TRACKS, *MuxCore.INPUTS), (ch.ROBOT_CMD, ch.MUX_STATUS), ch.TRACKS),),
            mux_args),
    Process("bridge", "services.bridge", (
        Variant((), (ch.ROBOT_CMD, ch.TRACKS, ch.ROBOT_STATE), (), None),
        Variant(("--ros-in", "true"), (ch.ROBOT_CMD, ch.TRACKS), (ch.CAMERA_IMAGE, ch.ROBOT_STATE, ch.DEPTH), None)),
            bridge_args, asked="ros2_bridge", keyless=True),
)


def process(name: str) -> Process:
    for p in PROCESSES:
        if p.name == name:
            return p
    raise KeyError(f"unknown process {name!r}; known: {', '.join(p.name for p in PROCESSES)}")


def service_args(ns: argparse.Namespace) -> dict[str, list[str]]:
    """Every process's arguments for this launcher run, then its --extra SERVICE:ARG ones."""
    args = {p.name: [*p.launch_args(ns), *shortcut_args(ns, p.name), "--log-level", "INFO"] for p in PROCESSES}
    for item in ns.extra:
        name, _, arg = item.partition(":")
        if name not in args:
            raise KeyError(f"--extra {item!r}: unknown service {name!r}; valid: {', '.join(args)}")
        args[name].append(arg)
    return args


def markdown_rows() -> list[str]:
    """The README's table of services, one row per process; channels that differ by variant are
    given per variant."""
    def channels(p: Process, pick) -> str:
        lists = [pick(v) for v in p.variants]
        if len(set(lists)) == 1:
            return ", ".join(lists[0]) or "(none)"
        return " or ".join(f"{', '.join(names) or '(none)'} ({f'`{chr(32).join(v.args)}`' if v.args else 'default'})"
                           for v, names in zip(p.variants, lists))

    return [f"| {p.name} | `{p.module}` | {channels(p, lambda v: v.inputs)} | {channels(p, lambda v: v.outputs)} |"
            for p in PROCESSES]


if __name__ == "__main__":
    OneLineParser(prog="python -m services.launcher.processes",
                            description="Prints the README's table of services and their channels.").parse_args()
    print("\n".join(["| service | module | in | out |", "|---|---|---|---|", *markdown_rows()]))
