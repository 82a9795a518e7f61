"""Starts the whole stack from the declarative process list, supervises it, records it, reports.

    python -m services.launcher --target sim [--scenario random --backend oracle --mode shared ...]

Every service runs as its own process on the bus the launcher runs on (deploy/start-sim.sh puts it in
a private network namespace). A service that dies is restarted with exponential backoff; one whose
heartbeat stops for --watchdog-s (hung, or stopped) is killed and restarted the same way; one that
crashes QUICK_CRASHES_MAX times within QUICK_CRASH_S of starting stops the stack with its last log
lines (exit 2). Ctrl-C or SIGTERM stops everything within about 2 s and still writes the report,
marked as stopped early. All traffic is recorded with lcm-logger. With --target sim the run ends when
the simulator has published --frames frames; with --replay (the robot's dry run) when the log is
played. The report folder then holds summary.json and summary.md (the resolved settings first), a
plot and the log.
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from services.detector import BACKENDS
from services.dqn.core import ControllerConfig
from services.launcher.checks import UsageError, check_before_start
from services.launcher.metrics import LOST_LIMIT_FRAMES
from services.launcher.processes import add_shortcuts
from services.launcher.run import StackRun
from services.mux.core import MODES as MUX_MODES
from services.mux.core import MuxConfig
from services.runtime import channels as ch
from services.runtime.cli import OneLineParser
from services.runtime.service import setup_logging
from services.sim import CLOCKS
from sim.diver import DEFAULT_SCENARIO, SCENARIOS
from sim.params import FLIPPERS

log = logging.getLogger("aquatrack.launcher")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m services.launcher", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--target", choices=("sim", "robot"), default="sim", help="which processes to start")
    p.add_argument("--lcm-url", default=None, help="bus URL ($LCM_DEFAULT_URL when not given)")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, choices=sorted(SCENARIOS), help="diver scenario (sim)")
    p.add_argument("--seed", type=int, default=0, help="seed of the run")
    p.add_argument("--bus-auth", action=argparse.BooleanOptionalAction, default=False,
                   help="authenticate ROBOT_CMD, SIM_CONTROL and the rate proposals: HMAC-SHA256 with a key made "
                        "for this run (mode 0600, in a private temporary folder, deleted at the end); "
                        "deploy/start-sim.sh and deploy/start-robot.sh turn it on")
    p.add_argument("--bus-key-file", type=Path, default=None,
                   help="authenticate with this existing key (mode 0600) instead, e.g. one the robot's driver also "
                        "reads; implies --bus-auth")
    p.add_argument("--backend", default=None, choices=BACKENDS,
                   help="detector backend (not given: oracle in simulation, cnn on the robot, and for a dry run "
                        "the one the log's channels call for)")
    p.add_argument("--mode", default=MuxConfig.mode, choices=tuple(MUX_MODES), help="controller mode")
    p.add_argument("--history", type=int, default=ControllerConfig.history, help="DQN history size H")
    p.add_argument("--policy", type=Path, default=None,
                   help="DQN checkpoint (.pt, its network as trained), or an exported policy (.onnx: a DQN's, or a "
                        "rate policy of benchmark 2's PPO or residual arms; acted from by onnxruntime without torch, "
                        "with --training false); not given: the shipped policy for this history size if present; "
                        "'none': fresh weights")
    p.add_argument("--training", default=str(ControllerConfig.training).lower(), choices=("true", "false"),
                   help="DQN learns online")
    p.add_argument("--save-policy", type=Path, default=None, help="where the DQN writes checkpoints")
    p.add_argument("--clock", default=CLOCKS[0], choices=CLOCKS, help="simulator clock")
    p.add_argument("--frames", type=int, default=ch.TRIAL_FRAMES,
                   help="frames to simulate (sim): 3 min of simulated time; 0: until stopped (Ctrl-C)")
    p.add_argument("--faulty-flipper", action="append", default=[], choices=FLIPPERS, help="a dead flipper (repeat)")
    add_shortcuts(p)
    p.add_argument("--random-setpoints", action="store_true", help="PID random setpoints (curriculum stage 1)")
    p.add_argument("--lost-limit-frames", type=int, default=LOST_LIMIT_FRAMES, help="lost this long = lost beyond recovery")
    p.add_argument("--on-lost", default="reset", choices=("reset", "stop", "continue"),
                   help="sim: when the target is lost beyond recovery, reset the scenario (a new trial), end the "
                        "run, or carry on searching")
    p.add_argument("--report-dir", type=Path, default=None, help="report folder (not given: runs/<date-time>)")
    p.add_argument("--no-record", action="store_true", help="do not run lcm-logger")
    p.add_argument("--tensorboard", action="store_true",
                   help="the DQN writes TensorBoard event files under REPORT/tensorboard (tensorboard --logdir REPORT)")
    p.add_argument("--mcap", action="store_true",
                   help="also write run.mcap beside run.lcmlog at the end (services.tools.to_mcap: Foxglove, PlotJuggler)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--extra", action="append", default=[], metavar="SERVICE:ARG",
                   help="pass an argument to one service, e.g. --extra mux:--max-area=0.2 (repeat)")
    p.add_argument("--camera-source", default=None,
                   help="robot: OpenCV camera source (device index, URL, file); not given: the camera service's default")
    p.add_argument("--replay", type=Path, default=None,
                   help="robot dry run: play this lcm-log's frames (CAMERA_IMAGE or ORACLE_DETECTIONS), DEPTH and ROBOT_STATE "
                        "instead of the camera, paced by message time; ends with it. A ROS 2 bag (a folder with "
                        "metadata.yaml, or an .mcap / .db3 file) is taken as its camera, depth and odometry topics")
    p.add_argument("--foxglove", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                   help="serve the live bus on a Foxglove WebSocket (services.tools.foxglove_live) on PORT (8765 if "
                        "not given), on localhost; deploy/start-sim.sh makes it reachable from the host")
    p.add_argument("--ros2-bridge", action="store_true",
                   help="also start the ROS 2 bridge (services.bridge): ROBOT_CMD, TRACKS and ROBOT_STATE on ROS 2 "
                        "topics over Cyclone DDS, within the run's network (inside the private namespace in a "
                        "simulation); it holds no bus key")
    p.add_argument("--ros2-in", action="store_true",
                   help="with --ros2-bridge: the bridge also takes a ROS 2 driver's camera, odometry and depth "
                        "topics into the stack (its --camera-topic etc.: --extra bridge:--camera-topic=/cam)")
    p.add_argument("--bag-camera-topic", default=None,
                   help="dry run of a ROS 2 bag: its Image or CompressedImage topic (default: /camera/image_raw/compressed, "
                        "else /camera/image_raw)")
    p.add_argument("--bag-depth-topic", default="/depth/pressure",
                   help="dry run of a ROS 2 bag: its sensor_msgs/FluidPressure topic, into DEPTH")
    p.add_argument("--bag-state-topic", default="/odom", help="dry run of a ROS 2 bag: its nav_msgs/Odometry topic, "
                                                              "into ROBOT_STATE")
    p.add_argument("--replay-speed", type=float, default=1.0,
                   help="dry run: playback speed by message time (1: as recorded in simulated time; 0: as fast as "
                        "the stack answers; at any speed each frame waits for its ROBOT_CMD, up to 1 s)")
    p.add_argument("--accept-damaged-log", action="store_true",
                   help="dry run: play the readable part of a damaged log (it is still reported) instead of refusing it")
    p.add_argument("--watchdog-s", type=float, default=2.0,
                   help="kill and restart a service whose heartbeat (1 Hz) stopped for this long; 0: no watchdog")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                   help="the launcher's logging level (the services log at INFO to their own files)")
    return p


def main(argv=None) -> int:
    """Checks everything it cheaply can before any process starts (one line and exit 2 on a problem,
    nothing left behind), then runs the stack, writes the report and prints the summary."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ns = build_parser().parse_args(argv)
    setup_logging(ns.log_level)
    try:
        checked = check_before_start(ns)
    except UsageError as exc:
        print(f"launcher: {exc}", file=sys.stderr)
        return 2
    return StackRun(ns, checked, argv).execute()
