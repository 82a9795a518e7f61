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
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import aquatrack
from services.dqn.defaults import ROBOT_DQN_DEFAULTS
from services.launcher.dryrun import DryRunError, DryRunMonitor, pick_backend
from services.launcher.metrics import BLOCK_FRAMES, HIST_EDGES, TrialMetrics
from services.launcher.trial_policy import lost_beyond_recovery_now, reset_seed
from services.mux.core import MuxConfig
from services.runtime import channels as ch
from services.runtime.bus import Bus, BusKeyError, read_key, write_key
from services.runtime.freshness import FrameOrder
from services.runtime.modelfile import sha256_of
from services.runtime.processes import PROCESSES, Process
from services.runtime.service import heartbeat_message, setup_logging
from sim.diver import SCENARIOS
from sim.params import FLIPPERS, FOG_REGIONS, HYDRO_MODELS, SwimmerParams

log = logging.getLogger("aquatrack.launcher")
SHIPPED_POLICIES = Path(__file__).resolve().parents[1] / "dqn" / "policies"
BACKENDS = ("oracle", "cnn", "color", "yolo")
QUICK_CRASH_S = 5.0
"""A service that exits non-zero within this long of its start has crashed at start [s]."""
QUICK_CRASHES_MAX = 3
"""Quick crashes in a row after which the launcher gives up: the stack stops with the reason."""


@dataclass
class Child:
    proc: Process
    args: list[str]
    popen: subprocess.Popen | None = None
    restarts: int = 0
    next_start: float = 0.0
    backoff_s: float = 0.5
    started_at: float = 0.0
    quick_crashes: int = 0
    """Exits within QUICK_CRASH_S of the start, in a row."""
    watchdog_kills: int = 0


class StartupFailure(RuntimeError):
    """A service keeps crashing right after it starts: a bad argument, file or device, not bad luck."""

    def __init__(self, child: Child, code: int, log_path: Path):
        lines = log_path.read_text(errors="replace").splitlines() if log_path.is_file() else []
        self.service, self.code, self.log_tail = child.proc.name, code, lines[-12:]
        super().__init__(f"{self.service} exited with {code} within {QUICK_CRASH_S:.0f} s of starting, "
                         f"{child.quick_crashes} times in a row; stopping the stack. Last lines of {log_path}:")


class Supervisor:
    """Keeps every child running: a crash restarts it after a backoff that doubles up to 8 s."""

    def __init__(self, children: list[Child], url: str, log_dir: Path, watchdog_s: float = 0.0):
        self.children, self.url, self.log_dir = children, url, log_dir
        self.watchdog_s = watchdog_s
        self.events: list[dict] = []
        self.last_beat: dict[str, float] = {}
        """Monotonic time of each running child's last heartbeat (from its own pid)."""
        self.foreign: dict[str, int] = {}
        """Foreign messages (second sender, replayed, failed authentication) each service dropped, from
        its last heartbeat that had any."""

    def on_heartbeat(self, msg: aquatrack.heartbeat_t) -> None:
        if msg.foreign:
            self.foreign[msg.service] = msg.foreign
        for child in self.children:
            if child.proc.name == msg.service and child.popen is not None and child.popen.pid == msg.pid:
                self.last_beat[msg.service] = time.monotonic()

    def watchdog(self) -> None:
        """Kills a child whose heartbeat stopped for watchdog_s (hung, or stopped with SIGSTOP); poll()
        then restarts it like a crashed one. Watches a child only once it has beaten."""
        if self.watchdog_s <= 0:
            return
        now = time.monotonic()
        for child in self.children:
            beat = self.last_beat.get(child.proc.name)
            if child.popen is None or beat is None or now - beat <= self.watchdog_s:
                continue
            log.warning("%s sent no heartbeat for %.1f s: killed by the watchdog, to be restarted", child.proc.name,
                        now - beat)
            self.events.append({"t": time.time(), "event": "watchdog", "service": child.proc.name,
                                "pid": child.popen.pid, "silent_s": round(now - beat, 2)})
            child.popen.kill()
            child.watchdog_kills += 1
            del self.last_beat[child.proc.name]

    def start(self, child: Child) -> None:
        env = dict(os.environ, AQUATRACK_RESTARTS=str(child.restarts), PYTHONUNBUFFERED="1")
        out = open(self.log_dir / f"{child.proc.name}.log", "a")
        child.popen = subprocess.Popen([sys.executable, "-m", child.proc.module, "--lcm-url", self.url, *child.args],
                                       env=env, stdout=out, stderr=subprocess.STDOUT)
        out.close()
        child.started_at = time.monotonic()
        self.last_beat.pop(child.proc.name, None)
        self.events.append({"t": time.time(), "event": "start", "service": child.proc.name, "pid": child.popen.pid,
                            "restarts": child.restarts})

    def start_all(self, bus: Bus, last: str = "sim", timeout_s: float = 60.0, should_stop=lambda: False) -> None:
        """Starts every child, ``last`` only once all the others beat: in lockstep no frame is
        simulated before the whole pipeline listens. Returns early when ``should_stop()``."""
        alive: set[str] = set()
        sub = bus.subscribe(ch.HEARTBEAT, lambda hb: alive.add(hb.service))
        others = [c for c in self.children if c.proc.name != last]
        for child in others:
            self.start(child)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not {c.proc.name for c in others} <= alive and not should_stop():
            bus.handle(0.05)
            self.poll(finished=set())  # restarts a crashed service; raises StartupFailure on repeated quick crashes
        bus.lcm.unsubscribe(sub)
        if should_stop():
            return
        missing = {c.proc.name for c in others} - alive
        if missing:
            log.warning("no heartbeat from %s after %.0f s; starting %s anyway", sorted(missing), timeout_s, last)
        for child in self.children:
            if child.proc.name == last:
                self.start(child)

    def poll(self, finished: set[str]) -> list[str]:
        """Restarts crashed children; returns the names that exited by themselves with code 0 and are
        in ``finished`` (their exit ends the run)."""
        done = []
        now = time.monotonic()
        for child in self.children:
            if child.popen is None:
                if child.started_at and now >= child.next_start:  # crashed earlier: its restart is due
                    self.start(child)
                continue
            code = child.popen.poll()
            if code is None:
                continue
            if code == 0 and child.proc.name in finished:
                done.append(child.proc.name)
                continue
            self.events.append({"t": time.time(), "event": "exit", "service": child.proc.name, "code": code})
            child.quick_crashes = child.quick_crashes + 1 if now - child.started_at < QUICK_CRASH_S else 0
            if child.quick_crashes >= QUICK_CRASHES_MAX:
                child.popen = None
                raise StartupFailure(child, code, self.log_dir / f"{child.proc.name}.log")
            log.warning("%s exited with %s; restart in %.1f s", child.proc.name, code, child.backoff_s)
            child.popen = None
            child.restarts += 1
            child.next_start = now + child.backoff_s
            child.backoff_s = min(8.0, child.backoff_s * 2)
        return done

    def stop_all(self, timeout_s: float = 3.0) -> None:
        for child in self.children:
            if child.popen is not None and child.popen.poll() is None:
                child.popen.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for child in self.children:
            if child.popen is not None:
                try:
                    child.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    child.popen.kill()
                    child.popen.wait()


class OneLineErrors(argparse.ArgumentParser):
    """A bad flag or value: one line naming it (with the valid values for a choice), not the whole usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = OneLineErrors(prog="python -m services.launcher", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--target", choices=("sim", "robot"), default="sim", help="which processes to start")
    p.add_argument("--lcm-url", default=None, help="bus URL ($LCM_DEFAULT_URL when not given)")
    p.add_argument("--scenario", default="random", choices=sorted(SCENARIOS), help="diver scenario (sim)")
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
    p.add_argument("--mode", default="shared", choices=("pid_only", "shared", "rl_only"), help="controller mode")
    p.add_argument("--history", type=int, default=20, help="DQN history size H")
    p.add_argument("--policy", type=Path, default=None,
                   help="DQN checkpoint (.pt), or an exported policy (.onnx: acted from by onnxruntime without torch, "
                        "with --training false); not given: the shipped policy for this history size if present; "
                        "'none': fresh weights")
    p.add_argument("--training", default="true", choices=("true", "false"), help="DQN learns online")
    p.add_argument("--save-policy", type=Path, default=None, help="where the DQN writes checkpoints")
    p.add_argument("--clock", default="lockstep", choices=("lockstep", "realtime"), help="simulator clock")
    p.add_argument("--frames", type=int, default=4500, help="frames to simulate (sim): 4500 = 3 min at 25 Hz")
    p.add_argument("--faulty-flipper", action="append", default=[], choices=FLIPPERS, help="a dead flipper (repeat)")
    p.add_argument("--hydro", default=SwimmerParams.hydro, choices=HYDRO_MODELS,
                   help="simulator hydrodynamics: coupled 6-DOF or the simple per-axis model (sim)")
    p.add_argument("--angular-damping-scale", type=float, default=1.0, help="angular damping multiplier (sim)")
    p.add_argument("--buoyancy-coef", type=float, default=1.0, help="B_coef (sim)")
    p.add_argument("--fog-region", default="none", choices=tuple(FOG_REGIONS), help="fog region (sim)")
    p.add_argument("--confidence-weight", type=float, default=0.0, help="detection-confidence reward term (DQN)")
    p.add_argument("--random-setpoints", action="store_true", help="PID random setpoints (curriculum stage 1)")
    p.add_argument("--outer-margin-start", type=float, default=0.2, help="mux outer margin at the start")
    p.add_argument("--outer-margin-decay-frames", type=int, default=0, help="frames to shrink the margin to 0")
    p.add_argument("--lost-limit-frames", type=int, default=250, help="lost this long = lost beyond recovery")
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
    p.add_argument("--camera-source", default="0", help="robot: OpenCV camera source (device index, URL, file)")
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


def resolve_policy(ns: argparse.Namespace) -> Path | None:
    """--policy, else the shipped policy for this history size when there is one; None: fresh weights."""
    if ns.policy is None:
        shipped = SHIPPED_POLICIES / f"dqn_h{ns.history}.pt"
        return shipped if shipped.is_file() else None
    return None if str(ns.policy) == "none" else ns.policy


def service_args(ns: argparse.Namespace) -> dict[str, list[str]]:
    policy = resolve_policy(ns)
    # frames older than this are stale where time is real (the robot, the realtime simulator); lockstep
    # and dry runs (replays) keep only the order checks
    frame_lag_s = 0.2 if (ns.clock == "realtime" or ns.target == "robot") and ns.replay is None else 0.0
    faulty = ["true" if f in ns.faulty_flipper else "false" for f in FLIPPERS]
    args = {
        "sim": ["--clock", ns.clock, "--max-frames", str(ns.frames), "--scenario", ns.scenario, "--seed", str(ns.seed),
                "--mode", "oracle" if ns.backend == "oracle" else "render", "--flipper-faulty", *faulty, "--hydro", ns.hydro,
                "--angular-damping-scale", str(ns.angular_damping_scale), "--buoyancy-coef", str(ns.buoyancy_coef),
                "--fog-region", ns.fog_region, "--log-level", "INFO"],
        "detector": ["--backend", ns.backend, "--log-level", "INFO", "--max-frame-lag-s", str(frame_lag_s)],
        "pid": ["--random-setpoints", str(ns.random_setpoints).lower(), "--seed", str(ns.seed), "--log-level", "INFO"],
        "dqn": ["--history", str(ns.history), "--training", ns.training, "--seed", str(ns.seed),
                "--confidence-weight", str(ns.confidence_weight), "--log-level", "INFO"]
               + ([("--onnx" if policy.suffix == ".onnx" else "--checkpoint"), str(policy)] if policy else [])
               + (["--save-path", str(ns.save_policy)] if ns.save_policy else [])
               + (["--tensorboard-dir", str(ns.report_dir / "tensorboard")] if ns.tensorboard else []),
        "spiral": ["--log-level", "INFO"],
        "camera": ["--source", ns.camera_source, "--log-level", "INFO"],
        "mux": ["--mode", ns.mode, "--seed", str(ns.seed), "--outer-margin-start", str(ns.outer_margin_start),
                "--outer-margin-decay-frames", str(ns.outer_margin_decay_frames), "--log-level", "INFO",
                # lockstep: wait for every live controller (a dead one is skipped after 3 misses), so a
                # loaded machine slows the run instead of changing it; realtime: a frame's budget
                "--input-wait-s", "0.5" if ns.clock == "lockstep" else "0.03", "--max-frame-lag-s", str(frame_lag_s)],
    }
    for item in ns.extra:
        name, _, arg = item.partition(":")
        if name not in args:
            raise SystemExit(f"--extra {item!r}: unknown service {name!r}; valid: {', '.join(args)}")
        args[name].append(arg)
    return args


MUX_SOURCES = {"dqn": "the DQN drove", "pid": "the PID drove (pid_only, or the outer region in shared mode)",
               "spiral": "the spiral search, looking for a lost target", "random": "the shield's random "
               "exploration in the outer region (shared mode)", "stop": "no command: stale inputs or a safety stop"}
"""What each mux source in the report means."""


def extra_value(ns: argparse.Namespace, service: str, flag: str, default):
    """The last --extra SERVICE:--flag=value for a flag, else the default."""
    value = default
    for item in ns.extra:
        name, _, arg = item.partition(":")
        key, _, text = arg.partition("=")
        if name == service and key == "--" + flag.replace("_", "-"):
            value = type(default)(text)
    return value


def resolved_config(ns: argparse.Namespace, policy: Path | None) -> dict:
    """The settings that decide what a run means, for the top of its report."""
    dqn_runs = ns.mode != "pid_only"
    learning = dqn_runs and ns.training == "true"
    eps = {k: extra_value(ns, "dqn", k, ROBOT_DQN_DEFAULTS[k]) for k in ("epsilon_start", "epsilon_end",
                                                                        "epsilon_decay_steps")}
    random_p = extra_value(ns, "mux", "random_action_prob", MuxConfig().random_action_prob)
    config = {"target": ns.target, "mode": ns.mode, "backend": ns.backend, "seed": ns.seed,
              "policy": (str(policy) if policy else "fresh weights") if dqn_runs else "none (PID only)",
              "policy_sha256": sha256_of(policy) if dqn_runs and policy and policy.is_file() else None,
              "history": ns.history if dqn_runs else None, "dqn_learning": learning,
              "dqn_exploration": (f"epsilon {eps['epsilon_start']} -> {eps['epsilon_end']} over "
                                  f"{eps['epsilon_decay_steps']} steps" if learning else "none (greedy)")
              if dqn_runs else "none",
              "shield_exploration": f"random actions with p = {random_p} in the outer region"
              if ns.mode == "shared" and random_p > 0 else "none",
              "confidence_weight": ns.confidence_weight, "extra": list(ns.extra),
              "bus": {"1": "private network namespace", "ttl0": "host network, ttl=0"}.get(
                  os.environ.get("AQUATRACK_ISOLATED", ""), "host network")}
    if ns.target == "sim":
        config.update({"scenario": ns.scenario, "frames": ns.frames, "clock": ns.clock, "hydro": ns.hydro,
                       "faulty_flippers": list(ns.faulty_flipper), "angular_damping_scale": ns.angular_damping_scale,
                       "buoyancy_coef": ns.buoyancy_coef, "fog_region": ns.fog_region,
                       "lost_limit_frames": ns.lost_limit_frames, "on_lost": ns.on_lost})
    if ns.replay is not None:
        config.update({"replay": str(ns.replay), "replay_speed": ns.replay_speed})
    return config


def write_report(report_dir: Path, summary: dict, metrics: TrialMetrics) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    (report_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    cfg = summary["config"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    blocks = np.asarray(metrics.block_means).reshape(-1, 2)
    frames_at = (np.arange(len(blocks)) + 0.5) * BLOCK_FRAMES
    for column, label in ((0, "yaw (x) term"), (1, "pitch (y) term")):
        axes[0].plot(frames_at, blocks[:, column], marker="." if len(blocks) < 20 else None, label=label)
    axes[0].set(title=f"reward term, mean per {BLOCK_FRAMES} frames (lost: 0)", xlabel="frame",
                ylabel="reward term [0..1]", ylim=(0, 1.05))
    axes[0].legend()
    share = summary["metrics"]["mux_share"]
    axes[1].bar(list(share), [100 * v for v in share.values()])
    axes[1].set(title="who drove: share of frames per mux source", ylabel="% of frames")
    axes[2].stairs(metrics.target_x_hist, HIST_EDGES, fill=True)
    axes[2].set(title="target x_c while visible", xlabel="x_c (-1 left edge, +1 right edge)", ylabel="frames")
    where = (f"{cfg.get('scenario', 'robot')} scenario, seed {cfg['seed']}, {cfg.get('hydro', '')} model, "
             if cfg["target"] == "sim" else f"robot{' dry run' if cfg.get('replay') else ''}, ")
    fig.suptitle(f"aquatrack run: {where}{cfg['mode']} mode, {cfg['backend']} detector, DQN learning "
                 f"{'on' if cfg['dqn_learning'] else 'off'}; policy {cfg['policy']}", fontsize=10)
    fig.text(0.5, 0.01, "mux sources: " + "; ".join(f"{k}: {v}" for k, v in MUX_SOURCES.items() if k in share),
             ha="center", fontsize=7, wrap=True)
    fig.tight_layout(rect=(0, 0.05, 1, 0.95))
    fig.savefig(report_dir / "summary.png", dpi=100)
    plt.close(fig)
    m = summary["metrics"]
    lines = ["# aquatrack run", "", "| setting | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in cfg.items() if v not in (None, [], "")]
    lines += ["", f"- command: `{summary['command']}`", f"- wall time: {summary['wall_s']:.1f} s",
              f"- frames: {m['frames']} (tracking length {m['tracking_length']}, "
              f"lost beyond recovery: {m['lost_beyond_recovery']})",
              f"- cumulative reward: yaw {m['cumulative_reward_yaw']:.1f}, pitch {m['cumulative_reward_pitch']:.1f}",
              f"- immediate reward average: yaw {m['immediate_reward_yaw']:.3f}, pitch {m['immediate_reward_pitch']:.3f}",
              "- mux share: " + ", ".join(f"{k} {v:.1%} ({MUX_SOURCES.get(k, k)})" for k, v in m["mux_share"].items()),
              f"- restarts: {summary['restarts']}" + (f" (after a silent heartbeat, by the watchdog: "
                                                       f"{summary['watchdog_restarts']})"
                                                       if summary.get("watchdog_restarts") else ""),
              "", "![summary](summary.png)", ""]
    if summary.get("stopped_early"):
        lines.insert(lines.index("| setting | value |") - 1,
                     f"- **stopped early** ({summary['stopped_early']}): the figures cover the frames run until then")
    dry = summary.get("dry_run")
    if dry:
        latency = dry["frame_to_cmd_latency_ms_median"]
        lines[-3:-3] = ["", "## Dry run (open loop)", "",
                        "The recorded frames came as recorded: the commands moved nothing, so the reward above is "
                        "the recorded run's, not this stack's result.", "",
                        f"- ROBOT_CMD: {dry['robot_cmd_count']} commands, {dry['robot_cmd_hz']:.1f} Hz",
                        f"- frame -> ROBOT_CMD latency: median {latency:.1f} ms, p99 "
                        f"{dry['frame_to_cmd_latency_ms_p99']:.1f} ms" if latency is not None else
                        "- frame -> ROBOT_CMD latency: no command matched a frame",
                        "- mux reasons: " + ", ".join(f"{r} ({n})" for r, n in dry["mux_reasons"].items())]
    (report_dir / "summary.md").write_text("\n".join(lines))


def stop_logger(logger: subprocess.Popen, bus: Bus, restarts: int, started: float, timeout_s: float = 5.0) -> None:
    """Stops lcm-logger with every packet of the run on disk. lcm-logger 1.5.3 acts on SIGINT, and
    writes a packet, only when a later packet arrives; with the stack stopped none would, so the
    launcher's own heartbeat (total restarts) follows the signal until the logger has exited. A logger
    that still does not stop is killed with a warning: the run's report is never lost to it."""
    time.sleep(0.3)  # packets still in flight reach the logger first
    logger.send_signal(signal.SIGINT)
    deadline = time.monotonic() + timeout_s
    while logger.poll() is None and time.monotonic() < deadline:
        bus.publish(ch.HEARTBEAT, heartbeat_message("launcher", bus, restarts, started))
        try:
            logger.wait(timeout=0.1)
        except subprocess.TimeoutExpired:
            pass
    if logger.poll() is None:
        log.warning("lcm-logger did not stop within %.0f s of SIGINT: killed", timeout_s)
        logger.kill()
        logger.wait()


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
    metrics = TrialMetrics(lost_limit_frames=ns.lost_limit_frames)
    stopping: list[bool] = []
    tracks_order = FrameOrder()  # forged or repeated TRACKS are not counted as frames

    def count_tracks(msg) -> None:
        tracks_order.check(msg.frame_seq, msg.utime, time.monotonic())  # InputError: the bus drops and counts
        metrics.on_tracks(msg)

    bus.subscribe(ch.TRACKS, count_tracks)
    foreign_control: list[str] = []

    def on_control(msg) -> None:  # every authentic SIM_CONTROL; the launcher is its only legitimate sender
        if msg.sender_id != bus.sender_id:
            foreign_control.append(f"command {msg.command} from sender {msg.sender_id:x}")
            log.warning("SIM_CONTROL %s: not sent by this launcher", foreign_control[-1])

    bus.subscribe(ch.SIM_CONTROL, on_control, one_sender=False)
    bus.subscribe(ch.MUX_STATUS, metrics.on_mux)
    ticks: list = []  # the simulator's last tick only: memory stays flat over any run length

    def on_tick(msg) -> None:
        ticks[:] = [msg]

    bus.subscribe(ch.SIM_TICK, on_tick)
    resets = []

    def after_tracks(msg) -> None:
        if ns.target == "sim" and lost_beyond_recovery_now(metrics) and ns.on_lost != "continue":
            if ns.on_lost == "stop":
                stopping.append(True)
                return
            reset = aquatrack.sim_control_t()
            reset.utime, reset.command = msg.utime, aquatrack.sim_control_t.COMMAND_RESET
            reset.seed = reset_seed(ns.seed, len(resets))
            bus.publish(ch.SIM_CONTROL, reset)
            resets.append(msg.frame_seq)
            log.info("target lost beyond recovery at frame %d: scenario reset", msg.frame_seq)

    bus.subscribe(ch.TRACKS, after_tracks)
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
                rtf = ticks[-1].real_time_factor if ticks else 0.0
                s = metrics.summary()
                mux = ", ".join(f"{k} {v:.0%}" for k, v in s["mux_share"].items())
                print(f"[{now - t0:6.1f} s] frame {ticks[-1].frame_seq if ticks else s['frames']}"
                      f"{'/' + str(ns.frames) if ns.target == 'sim' else ''}  x{rtf:.1f} real time  visible "
                      f"{s['visible_frames']}  reward yaw {s['immediate_reward_yaw']:.2f} pitch "
                      f"{s['immediate_reward_pitch']:.2f}  mux {mux}", flush=True)
        if stopping:  # the trial ended here (signal or target lost): count nothing the stack does after
            metrics.closed = True
        else:  # the simulator finished: take in what is still on its way (bounded)
            deadline = time.monotonic() + 2.0
            while bus.handle(0.05) and time.monotonic() < deadline:
                pass
    except StartupFailure as exc:
        failure = exc
    finally:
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
               "config": config, "wall_s": time.monotonic() - t0, "metrics": metrics.summary(),
               "restarts": {c.proc.name: c.restarts for c in children}, "events": supervisor.events,
               "watchdog_restarts": {c.proc.name: c.watchdog_kills for c in children if c.watchdog_kills},
               "scenario_resets_at_frames": resets,
               "stopped_early": f"by {signals[0]}" if signals else None,
               "lockstep_timeouts": ticks[-1].lockstep_timeouts if ticks else None,
               "frames_simulated": ticks[-1].frame_seq + 1 if ticks else 0,
               "frames_per_s": (ticks[-1].frame_seq + 1) / (time.monotonic() - t0) if ticks else 0.0,
               "bus_auth": key_file is not None,
               "foreign_messages_dropped": {**supervisor.foreign, **({"launcher": bus.counters.foreign}
                                                                     if bus.counters.foreign else {})},
               "foreign_sim_control": foreign_control,
               "dry_run": monitor.summary() if monitor else None}
    if ns.mcap and logger is not None and (report_dir / "run.lcmlog").is_file():
        from services.tools.to_mcap import convert

        summary["mcap"] = convert(report_dir / "run.lcmlog", report_dir / "run.mcap")
    write_report(report_dir, summary, metrics)
    m = summary["metrics"]
    mux = ", ".join(f"{k} {v:.1%}" for k, v in m["mux_share"].items())
    print(f"\n== summary ({report_dir}) ==\n" + ", ".join(f"{k} {v}" for k, v in config.items()
                                                        if k in ("mode", "backend", "scenario", "seed", "policy",
                                                                 "dqn_learning", "hydro"))
          + f"\nframes {m['frames']}  tracking length {m['tracking_length']}  "
          f"reward yaw {m['cumulative_reward_yaw']:.0f} pitch {m['cumulative_reward_pitch']:.0f}  "
          f"(immediate {m['immediate_reward_yaw']:.3f} / {m['immediate_reward_pitch']:.3f})\n"
          f"mux share {mux}\nrestarts {summary['restarts']}  wall {summary['wall_s']:.1f} s  "
          f"{summary['frames_per_s']:.0f} frames/s")
    if summary["dry_run"]:
        d = summary["dry_run"]
        print(f"dry run, open loop (the reward is the recorded run's): ROBOT_CMD {d['robot_cmd_hz']:.1f} Hz, latency "
              f"median {d['frame_to_cmd_latency_ms_median'] or float('nan'):.1f} ms; mux reasons {d['mux_reasons']}")
    if summary["foreign_messages_dropped"]:
        print(f"foreign messages dropped (second sender, replayed or unauthenticated): "
              f"{summary['foreign_messages_dropped']}")
    if foreign_control:
        print(f"launcher: the simulator obeyed SIM_CONTROL from another sender ({'; '.join(foreign_control[:3])}); "
              "rerun with --bus-auth", file=sys.stderr)
        return 1
    if ns.target == "sim" and m["frames"] == 0 and not signals:
        print(f"launcher: no frame was simulated; see {report_dir}/sim.log", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
