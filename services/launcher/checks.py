"""What the launcher checks before any process starts: numbers, paths, writable folders, model-file
checksums, backend prerequisites, and every service's arguments parsed by that service's own parser
(the only place its flags, defaults and choices are written). A problem is one line (UsageError) and
exit 2, with nothing started and no report folder left behind."""
from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from services.launcher.dryrun import DryRunError, LogScan, pick_backend, scan_log
from services.launcher.processes import PROCESSES, Process, service_args
from services.launcher.stack import policy_steps, resolve_policy
from services.ros2.types import Ros2Missing
from services.runtime import channels as ch
from services.runtime.bus import BusKeyError, read_key
from services.runtime.modelfile import ModelFileError, verify_file
from services.tools import from_rosbag
from services.tools.from_rosbag import is_bag


class UsageError(ValueError):
    """A flag, value, path or file the run cannot use; the message is the one line to print."""


@dataclass
class Checked:
    """What the checks resolved, for the run."""

    processes: list[Process]
    """The processes to start, in order."""
    args: dict[str, list[str]]
    """Each process's arguments (without the bus key)."""
    resolved: dict[str, dict]
    """Each process's every flag as its own parser resolved them (for the report)."""
    frame_channel: str | None
    """The dry run's frame channel (None: no dry run)."""
    log_scan: LogScan | None
    """The dry run's log, read through (where it is damaged)."""
    bag_inputs: dict | None
    """A ROS 2 bag dry run: what services.tools.from_rosbag took from the bag (None otherwise)."""
    policy: Path | None
    policy_steps: int
    """The policy's training steps (0: none loaded)."""


def check_numbers(ns: argparse.Namespace) -> None:
    rules = [("--frames", ns.frames >= 0, "0 (until stopped) or more"), ("--history", ns.history >= 1, "at least 1"),
             ("--lost-limit-frames", ns.lost_limit_frames >= 1, "at least 1"),
             ("--replay-speed", ns.replay_speed >= 0, "0 (as fast as the stack answers) or more"),
             ("--watchdog-s", ns.watchdog_s >= 0, "0 (off) or more")]
    for flag, ok, valid in rules:
        if not ok:
            raise UsageError(f"{flag} {getattr(ns, flag[2:].replace('-', '_'))}: must be {valid}")
    if ns.ros2_in and not ns.ros2_bridge:
        raise UsageError("--ros2-in is the bridge's input side: use it with --ros2-bridge")
    if ns.ros2_in and (ns.target == "sim" or ns.replay is not None):
        raise UsageError("--ros2-in takes a ROS 2 driver's camera, state and depth: on the robot, without --replay "
                         "(the simulator or the log publishes them here)")


def check_report_dir(path: Path) -> None:
    """The folder is, or can be made, a writable directory (nothing is created here)."""
    if path.exists() and not path.is_dir():
        raise UsageError(f"--report-dir {path}: exists and is not a folder")
    existing = next(p for p in (path, *path.parents) if p.exists())
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"--report-dir {path}: {existing} is not writable")


def check_policy(ns: argparse.Namespace, policy: Path | None) -> int:
    """The policy file is usable (a checkpoint, or an ONNX export with --training false); returns its
    training steps."""
    if policy is None:
        return 0
    if policy.is_dir():
        raise UsageError(f"--policy {policy}: is a folder, not a policy file (.pt or .onnx)")
    if policy.suffix not in (".pt", ".onnx"):
        raise UsageError(f"--policy {policy}: not a .pt checkpoint or an .onnx export")
    if policy.suffix == ".onnx" and ns.training == "true":
        raise UsageError(f"--policy {policy}: an ONNX policy is fixed: give --training false")
    try:
        verify_file(policy, "DQN policy")
        return policy_steps(policy)
    except ModelFileError as exc:
        raise UsageError(f"--policy: {exc}") from None
    except ValueError as exc:
        raise UsageError(f"--policy {exc}") from None


def check_backend(backend: str, detector: dict) -> None:
    """The detector backend's model file, where it needs one (``detector``: its resolved flags)."""
    try:
        if backend == "cnn":
            verify_file(Path(detector["weights"]), "CNN weights")
        if backend == "yolo":
            if not detector["yolo_model"]:
                raise UsageError("--backend yolo needs the robot's YOLO ONNX model: --extra detector:--yolo-model=PATH")
            if not Path(detector["yolo_model"]).is_file():
                raise UsageError(f"--extra detector:--yolo-model={detector['yolo_model']}: no such file")
    except ModelFileError as exc:
        raise UsageError(f"--backend {backend}: {exc}") from None


def check_replay(ns: argparse.Namespace) -> tuple[str | None, LogScan | None, dict | None]:
    """The dry run's frame channel (choosing the backend the log needs), its log read through and, for a ROS 2
    bag, what its conversion into an lcm-log of the stack's inputs took (ns.replay then names that log);
    (None, None, None) without --replay."""
    if ns.replay is None:
        return None, None, None
    if ns.target != "robot":
        raise UsageError("--replay is a dry run of the robot stack: use it with --target robot")
    bag_inputs = None
    if is_bag(ns.replay):
        bag_inputs = replay_bag(ns)
    elif ns.replay.is_dir():
        raise UsageError(f"dry run: {ns.replay}: is a folder, not an lcm-log (e.g. runs/<run>/run.lcmlog)")
    try:
        ns.backend, frame_channel = pick_backend(ns.replay, ns.backend)
    except DryRunError as exc:
        raise UsageError(str(exc)) from None
    scan = scan_log(ns.replay)
    damage = scan.damage(frame_channel)
    if damage and not ns.accept_damaged_log:
        raise UsageError(f"dry run: {ns.replay} {damage}; --accept-damaged-log plays the "
                         f"{scan.readable[frame_channel]} frames before it")
    return frame_channel, scan, bag_inputs


def replay_bag(ns: argparse.Namespace) -> dict:
    """Converts the dry run's ROS 2 bag into a temporary lcm-log of the stack's inputs (removed at exit), which
    ns.replay names from then on; one line for a bag the stack cannot take."""
    import atexit
    import shutil
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="aquatrack-bag-"))
    atexit.register(shutil.rmtree, folder, True)
    try:
        inputs = from_rosbag.convert(ns.replay, folder / "inputs.lcmlog", ns.bag_camera_topic, ns.bag_depth_topic,
                                     ns.bag_state_topic)
    except (from_rosbag.BagError, Ros2Missing) as exc:
        raise UsageError(str(exc)) from None
    if not inputs.written[ch.CAMERA_IMAGE]:
        raise UsageError(f"dry run: {ns.replay}: no frame of {inputs.camera_topic} could be read ({inputs.line()})")
    print(f"launcher: {inputs.line()}", flush=True)
    ns.replay = folder / "inputs.lcmlog"
    return inputs.summary()


class _ParseError(Exception):
    pass


def _raise(message: str):
    raise _ParseError(message)


@contextlib.contextmanager
def native_stderr_silenced():
    """File descriptor 2 to /dev/null for a while: pybullet prints its build time from C when imported,
    which would stand before the launcher's one-line errors."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def parse_service_args(process: Process, args: list[str]) -> dict:
    """The service's own parser on its arguments: its resolved flags, or UsageError with its message."""
    with native_stderr_silenced():
        module = importlib.import_module(process.module + ".__main__")
    parser = module.build_parser()
    parser.error = _raise  # one line here instead of the usage text and exit
    try:
        parsed = parser.parse_args(args)
    except _ParseError as exc:
        raise UsageError(f"{process.name}: {exc} (python -m {process.module} --help)") from None
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in sorted(vars(parsed).items())}


def check_before_start(ns: argparse.Namespace) -> Checked:
    """Every check, in the order a user fixes them; fills in the backend and the report folder."""
    check_numbers(ns)
    frame_channel, log_scan, bag_inputs = check_replay(ns)
    if ns.backend is None:
        ns.backend = "oracle" if ns.target == "sim" else "cnn"
    ns.report_dir = ns.report_dir or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    check_report_dir(ns.report_dir)
    if ns.bus_key_file is not None:
        try:
            read_key(ns.bus_key_file)
        except BusKeyError as exc:
            raise UsageError(str(exc)) from None
    policy = resolve_policy(ns)
    steps = check_policy(ns, policy)
    try:
        args = service_args(ns)
    except KeyError as exc:
        raise UsageError(exc.args[0]) from None
    wanted = [p for p in PROCESSES if (p.sim if ns.target == "sim" else p.robot)
              and (p.asked is None or getattr(ns, p.asked))]
    if ns.replay is not None or ns.ros2_in:  # the log, or the bridge from a ROS 2 driver, brings the frames
        wanted = [p for p in wanted if p.name != "camera"]
    resolved = {p.name: parse_service_args(p, args[p.name]) for p in wanted}
    check_backend(ns.backend, resolved["detector"])
    return Checked(wanted, args, resolved, frame_channel, log_scan, bag_inputs, policy, steps)
