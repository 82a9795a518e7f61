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
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from services.detector import BACKENDS
from services.dqn.core import ControllerConfig
from services.dqn.reward import RewardConfig
from services.launcher.dryrun import DryRunError, DryRunMonitor, pick_backend
from services.launcher.metrics import LOST_LIMIT_FRAMES
from services.launcher.processes import PROCESSES, service_args
from services.launcher.report import write_report
from services.launcher.stack import resolve_policy, resolved_config
from services.launcher.supervisor import Child, StartupFailure, Supervisor, stop_logger
from services.launcher.watch import RunWatch
from services.mux.core import MODES as MUX_MODES
from services.mux.core import MuxConfig
from services.runtime import channels as ch
from services.runtime.bus import Bus, BusKeyError, read_key, write_key
from services.runtime.service import setup_logging
from services.sim import CLOCKS
from sim.diver import DEFAULT_SCENARIO, SCENARIOS
from sim.params import FLIPPERS, FOG_REGIONS, HYDRO_MODELS, CameraParams, SwimmerParams

log = logging.getLogger("aquatrack.launcher")


class OneLineErrors(argparse.ArgumentParser):
    """A bad flag or value: one line naming it (with the valid values for a choice), not the whole usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineErrors(prog="python -m services.launcher", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--target", choices=("sim", "robot"), default="sim", help="which processes to start")
    p.add_argument("--lcm-url", default=None, help="bus URL ($LCM_DEFAULT_URL when not given)")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, choices=sorted(SCENARIOS), help="diver scenario (sim)")
    p.add_argument("--seed", type=int, default=0, help="seed of the run")
    p.add_argument("--bus-auth", action=argparse.BooleanOptionalAction, default=False,
                   help="authenticate ROBOT_CMD, SIM_CONTROL and the rate proposals: HMAC-SHA256 with a key made "
                        "for this run (mode 0600, in a private temporary folder, deleted at the end)")
    p.add_argument("--bus-key-file", type=Path, default=None,
                   help="authenticate with this existing key (mode 0600) instead, e.g. one the robot's driver also "
                        "reads; implies --bus-auth")
    p.add_argument("--backend", default=None, choices=BACKENDS,
                   help="detector backend (not given: oracle in simulation, cnn on the robot, and for a dry run "
                        "the one the log's channels call for)")
    p.add_argument("--mode", default=MuxConfig.mode, choices=tuple(MUX_MODES), help="controller mode")
    p.add_argument("--history", type=int, default=ControllerConfig.history, help="DQN history size H")
    p.add_argument("--policy", type=Path, default=None,
                   help="DQN checkpoint (.pt), or an exported policy (.onnx: acted from by onnxruntime without torch, "
                        "with --training false); not given: the shipped policy for this history size if present; "
                        "'none': fresh weights")
    p.add_argument("--training", default=str(ControllerConfig.training).lower(), choices=("true", "false"),
                   help="DQN learns online")
    p.add_argument("--save-policy", type=Path, default=None, help="where the DQN writes checkpoints")
    p.add_argument("--clock", default=CLOCKS[0], choices=CLOCKS, help="simulator clock")
    p.add_argument("--frames", type=int, default=ch.TRIAL_FRAMES, help="frames to simulate (sim): 3 min of simulated time")
    p.add_argument("--faulty-flipper", action="append", default=[], choices=FLIPPERS, help="a dead flipper (repeat)")
    p.add_argument("--hydro", default=SwimmerParams.hydro, choices=HYDRO_MODELS,
                   help="simulator hydrodynamics: coupled 6-DOF or the simple per-axis model (sim)")
    p.add_argument("--angular-damping-scale", type=float, default=SwimmerParams.angular_damping_scale,
                   help="angular damping multiplier (sim)")
    p.add_argument("--buoyancy-coef", type=float, default=SwimmerParams.buoyancy_coef, help="B_coef (sim)")
    p.add_argument("--fog-region", default=CameraParams.fog_region, choices=tuple(FOG_REGIONS), help="fog region (sim)")
    p.add_argument("--confidence-weight", type=float, default=RewardConfig.confidence_weight,
                   help="detection-confidence reward term (DQN)")
    p.add_argument("--random-setpoints", action="store_true", help="PID random setpoints (curriculum stage 1)")
    p.add_argument("--outer-margin-start", type=float, default=MuxConfig.outer_margin_start, help="mux outer margin at the start")
    p.add_argument("--outer-margin-decay-frames", type=int, default=MuxConfig.outer_margin_decay_frames,
                   help="frames to shrink the margin to 0")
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
                   help="robot dry run: play this lcm-log's frames (CAMERA_IMAGE or ORACLE_DETECTIONS) and DEPTH "
                        "instead of the camera, paced by message time; ends with it")
    p.add_argument("--replay-speed", type=float, default=1.0,
                   help="dry run: playback speed by message time (1: as recorded in simulated time; 0: as fast as "
                        "possible)")
    p.add_argument("--watchdog-s", type=float, default=2.0,
                   help="kill and restart a service whose heartbeat (1 Hz) stopped for this long; 0: no watchdog")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                   help="the launcher's logging level (the services log at INFO to their own files)")
    return p


def main(argv=None) -> int:
    ns = build_parser().parse_args(argv)
    setup_logging(ns.log_level)
    frame_channel = None
    if ns.replay is not None:
        if ns.target != "robot":
            print("launcher: --replay is a dry run of the robot stack: use it with --target robot", file=sys.stderr)
            return 2
        try:
            ns.backend, frame_channel = pick_backend(ns.replay, ns.backend)
        except DryRunError as exc:
            print(exc, file=sys.stderr)
            return 2
    elif ns.backend is None:
        ns.backend = "oracle" if ns.target == "sim" else "cnn"
    report_dir = ns.report_dir = ns.report_dir or Path("runs") / time.strftime("%Y%m%d-%H%M%S")
    report_dir.mkdir(parents=True, exist_ok=True)
    key_dir = (Path(tempfile.mkdtemp(prefix="aquatrack-bus-key-"))  # mode 0700
               if ns.bus_auth and ns.bus_key_file is None else None)
    key_file = ns.bus_key_file or (write_key(key_dir / "bus.key") if key_dir else None)
    try:
        bus = Bus(ns.lcm_url, read_key(key_file))
    except BusKeyError as exc:
        print(f"launcher: {exc}", file=sys.stderr)
        return 2
    args = service_args(ns)
    if key_file is not None:
        for service_argv in args.values():
            service_argv += ["--bus-key-file", str(key_file)]
    config = resolved_config(ns, resolve_policy(ns))
    wanted = [p for p in PROCESSES if (p.sim if ns.target == "sim" else p.robot)]
    if ns.replay is not None:
        wanted = [p for p in wanted if p.name != "camera"]
    children = [Child(p, args[p.name]) for p in wanted]  # the launcher sets every service's arguments
    supervisor = Supervisor(children, bus.url, report_dir, ns.watchdog_s)
    bus.subscribe(ch.HEARTBEAT, supervisor.on_heartbeat)
    logger = None
    if not ns.no_record:
        logger = subprocess.Popen([str(Path(sys.executable).parent / "lcm-logger"), "-q", "-f", "-l", bus.url,
                                   str(report_dir / "run.lcmlog")])
    watch = RunWatch(bus, ns, supervisor, logger)
    stopping = watch.stopping
    signals: list[str] = []

    def on_signal(signum, _frame) -> None:  # Ctrl-C or SIGTERM: stop now, keep the report
        signals.append(signal.Signals(signum).name)
        stopping.append(True)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    t0 = time.monotonic()
    last_progress = t0
    log.info("report folder %s; services %s", report_dir, [c.proc.name for c in children])
    log.info("run: %s", ", ".join(f"{k} {v}" for k, v in config.items() if v not in (None, [], "")))
    monitor = DryRunMonitor(bus, frame_channel) if frame_channel else None
    player = None
    failure: StartupFailure | None = None
    try:
        if ns.replay is not None:  # the log stands in for the camera (and the robot's depth sensor)
            supervisor.start_all(bus, last="", should_stop=lambda: bool(stopping))
            player = subprocess.Popen([sys.executable, "-m", "services.tools.play", str(ns.replay), "--lcm-url", bus.url,
                                       "--channels", f"^({frame_channel}|{ch.DEPTH})$", "--speed", str(ns.replay_speed)],
                                      stdout=subprocess.DEVNULL)
        else:
            supervisor.start_all(bus, last="sim" if ns.target == "sim" else "camera",
                                 should_stop=lambda: bool(stopping))
        if ns.target != "sim":
            watch.mark_cpu()  # no simulated frames to start from: from the stack's start
        while not stopping:
            if bus.handle(0.05):  # drain what is queued, so heartbeats are seen when they arrive (bounded)
                for _ in range(2000):
                    if not bus.handle(0.0):
                        break
            supervisor.watchdog()
            if supervisor.poll(finished={"sim", "camera"}) or (player is not None and player.poll() is not None):
                break
            now = time.monotonic()
            if not ns.quiet and now - last_progress >= 2.0:
                last_progress = now
                tick = watch.last_tick
                rtf = tick.real_time_factor if tick else 0.0
                s = watch.metrics.summary()
                mux = ", ".join(f"{k} {v:.0%}" for k, v in s["mux_share"].items())
                print(f"[{now - t0:6.1f} s] frame {tick.frame_seq if tick else s['frames']}"
                      f"{'/' + str(ns.frames) if ns.target == 'sim' else ''}  x{rtf:.1f} real time  visible "
                      f"{s['visible_frames']}  reward yaw {s['immediate_reward_yaw']:.2f} pitch "
                      f"{s['immediate_reward_pitch']:.2f}  mux {mux}", flush=True)
        if watch.cpu_marks:
            watch.mark_cpu()
        if stopping:  # the trial ended here (signal or target lost): count nothing the stack does after
            watch.metrics.closed = True
        else:  # the simulator finished: take in what is still on its way (bounded)
            deadline = time.monotonic() + 2.0
            while bus.handle(0.05) and time.monotonic() < deadline:
                pass
    except StartupFailure as exc:
        failure = exc
    finally:
        if len(watch.cpu_marks) == 1:  # ended by an exception: the end is now
            watch.mark_cpu()
        if player is not None and player.poll() is None:
            player.terminate()
            player.wait()
        supervisor.stop_all()
        if logger is not None:
            stop_logger(logger, bus, sum(c.restarts for c in children), t0)
        if key_dir is not None:
            shutil.rmtree(key_dir, ignore_errors=True)
    if failure is not None:
        print(f"launcher: {failure}", file=sys.stderr)
        for line in failure.log_tail:
            print(f"    {line}", file=sys.stderr)
        return 2
    summary = {"command": " ".join(["python -m services.launcher", *(argv if argv is not None else sys.argv[1:])]),
               "config": config, "wall_s": time.monotonic() - t0,
               "restarts": {c.proc.name: c.restarts for c in children}, "events": supervisor.events,
               "watchdog_restarts": {c.proc.name: c.watchdog_kills for c in children if c.watchdog_kills},
               "stopped_early": f"by {signals[0]}" if signals else None,
               "bus_auth": key_file is not None,
               "foreign_messages_dropped": {**supervisor.foreign, **({"launcher": bus.counters.foreign}
                                                                     if bus.counters.foreign else {})},
               "dry_run": monitor.summary() if monitor else None, **watch.summary(t0)}
    if ns.mcap and logger is not None and (report_dir / "run.lcmlog").is_file():
        from services.tools.to_mcap import convert

        summary["mcap"] = convert(report_dir / "run.lcmlog", report_dir / "run.mcap")
    write_report(report_dir, summary, watch.metrics)
    m = summary["metrics"]
    mux = ", ".join(f"{k} {v:.1%}" for k, v in m["mux_share"].items())
    print(f"\n== summary ({report_dir}) ==\n" + ", ".join(f"{k} {v}" for k, v in config.items()
                                                        if k in ("mode", "backend", "scenario", "seed", "policy",
                                                                 "dqn_learning", "hydro"))
          + f"\nframes {m['frames']}  tracking length {m['tracking_length']}  "
          f"reward yaw {m['cumulative_reward_yaw']:.0f} pitch {m['cumulative_reward_pitch']:.0f}  "
          f"(immediate {m['immediate_reward_yaw']:.3f} / {m['immediate_reward_pitch']:.3f})\n"
          f"mux share {mux}\nrestarts {summary['restarts']}  wall {summary['wall_s']:.1f} s  "
          + (f"{summary['frames_per_s_running']:.0f} frames/s from the first frame, " if summary["frames_per_s_running"]
             else "") + f"{summary['frames_per_s']:.0f} frames/s with the stack's start")
    if summary["dry_run"]:
        d = summary["dry_run"]
        print(f"dry run, open loop (the reward is the recorded run's): ROBOT_CMD {d['robot_cmd_hz']:.1f} Hz, latency "
              f"median {d['frame_to_cmd_latency_ms_median'] or float('nan'):.1f} ms; mux reasons {d['mux_reasons']}")
    if summary["foreign_messages_dropped"]:
        print(f"foreign messages dropped (second sender, replayed or unauthenticated): "
              f"{summary['foreign_messages_dropped']}")
    if watch.foreign_control:
        print(f"launcher: the simulator obeyed SIM_CONTROL from another sender ({'; '.join(watch.foreign_control[:3])}); "
              "rerun with --bus-auth", file=sys.stderr)
        return 1
    if ns.target == "sim" and m["frames"] == 0 and not signals:
        print(f"launcher: no frame was simulated; see {report_dir}/sim.log", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
