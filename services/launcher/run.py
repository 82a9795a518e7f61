"""One launcher run, after the checks: the bus and its key, lcm-logger, the supervised services, the
loop until the simulator (or the dry run's log) ends or a signal comes, then the report and the
console summary. Exit status: 0 done, 1 the run did not do what was asked (no frame, foreign control,
a service stopped by a configuration error mid-run), 2 a configuration error at start-up."""
from __future__ import annotations

import argparse
import logging
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import lcm

from services.launcher.checks import Checked
from services.launcher.dryrun import DryRunMonitor, dry_run_verdict
from services.launcher.report import rate_text, write_report
from services.launcher.stack import resolved_config
from services.launcher.supervisor import Child, StartupFailure, Supervisor, owned_by_launcher, stop_logger
from services.launcher.watch import RunWatch
from services.runtime import channels as ch
from services.runtime.bus import Bus, read_key, write_key

log = logging.getLogger("aquatrack.launcher")

PROGRESS_PERIOD_S = 2.0
"""Seconds between progress lines on the console."""
DRAIN_S = 2.0
"""Longest wait for messages still on their way once the simulator has finished [s]."""


BENCHMARK_RANKING = (
    "benchmark ranking (results/benchmark): 1. the tuned yaw/pitch PIDs (--mode pid_only), 2. the paper's DQN "
    "H=20: loss events beyond recovery (250 frames) per hour at the hardest level L6, 3.03 vs 3.60, rate ratio "
    "1.19 [0.73, 1.77]; at L0 0 vs 0.60 (current perception table): the paper's claim that the DQN tracks "
    "better is not reproduced")
"""The benchmark's verdict, printed under every run's summary (the README's top says the same)."""

CHECKOUT = Path(__file__).resolve().parents[2]
"""The repository the launcher runs from: paths inside it are written relative to it in the run's summary."""


def checkout_relative(value):
    """``value`` (a service's resolved config: dicts, lists, strings) with every absolute path inside the checkout
    made relative to it, so that a committed summary holds no machine's paths (e.g. the CNN's default weights)."""
    if isinstance(value, dict):
        return {k: checkout_relative(v) for k, v in value.items()}
    if isinstance(value, list):
        return [checkout_relative(v) for v in value]
    if isinstance(value, str) and value.startswith(str(CHECKOUT) + "/"):
        return value[len(str(CHECKOUT)) + 1:]
    return value


def logger_command(url: str, path: Path) -> list[str]:
    """lcm-logger itself, not the wheel's Python wrapper around it: its CPU is then the logger's, and the
    stop signal reaches the process that writes the log."""
    binary = Path(lcm.LCM_BIN_DIR) / "lcm-logger"
    if not binary.is_file():
        binary = Path(sys.executable).parent / "lcm-logger"
    return [str(binary), "-q", "-f", "-l", url, str(path)]


FOXGLOVE_SOCKET_ENV = "AQUATRACK_FOXGLOVE_SOCKET"
"""Set by deploy/start-sim.sh --foxglove: the Unix socket through which the host reaches the namespace's server."""


def foxglove_viewers(port: int, url: str, key_file: Path | None) -> list[subprocess.Popen]:
    """services.tools.foxglove_live on localhost:PORT with the run's key, and, where deploy/start-sim.sh relays
    the host's port into the run's network namespace, the relay's inner side (its Unix socket to that port)."""
    key = ["--bus-key-file", str(key_file)] if key_file is not None else []
    viewers = [subprocess.Popen([sys.executable, "-m", "services.tools.foxglove_live", "--port", str(port),
                                 "--lcm-url", url, *key], preexec_fn=owned_by_launcher, stdout=subprocess.DEVNULL)]
    socket = os.environ.get(FOXGLOVE_SOCKET_ENV)
    if socket:
        viewers.append(subprocess.Popen([sys.executable, "-m", "services.tools.relay", "--tcp", f"127.0.0.1:{port}",
                                         "--unix", socket, "--listen", "unix"], preexec_fn=owned_by_launcher))
    return viewers


class StackRun:
    def __init__(self, ns: argparse.Namespace, checked: Checked, argv: list[str]):
        self.ns, self.checked, self.argv = ns, checked, argv
        self.report_dir: Path = ns.report_dir
        self.key_dir: Path | None = None
        """The run's private key folder (--bus-auth without --bus-key-file), made once a signal can no longer
        leave it behind (execute)."""
        self.key_file: Path | None = ns.bus_key_file
        self.config = resolved_config(ns, checked.policy, checked.resolved, checked.policy_steps)
        self.signals: list[str] = []
        self.player: subprocess.Popen | None = None
        self.logger: subprocess.Popen | None = None
        self.viewers: list[subprocess.Popen] = []
        """foxglove_live and, inside a namespace, its relay to the host (--foxglove)."""
        self.failure: StartupFailure | None = None
        self.t0 = time.monotonic()

    def execute(self) -> int:
        """The run; its status is 128 + the signal's number when a signal stopped it (130 SIGINT, 143 SIGTERM),
        with the report of what ran until then."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # from here on a signal stops the run and keeps its report
            signal.signal(sig, self.on_signal)
        try:
            self.report_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f"launcher: --report-dir {self.report_dir}: cannot be made ({exc.strerror})", file=sys.stderr)
            return 2
        if self.ns.bus_auth and self.key_file is None:
            self.key_dir = Path(tempfile.mkdtemp(prefix="aquatrack-bus-key-"))  # mode 0700
            self.key_file = write_key(self.key_dir / "bus.key")
        self.bus = Bus(self.ns.lcm_url, read_key(self.key_file))
        key_args = ["--bus-key-file", str(self.key_file)] if self.key_file is not None else []
        self.children = [Child(p, self.checked.args[p.name] + ([] if p.keyless else key_args))
                         for p in self.checked.processes]
        self.supervisor = Supervisor(self.children, self.bus.url, self.report_dir, self.ns.watchdog_s)
        self.supervisor.may_fail = {"dqn"} if self.ns.target == "robot" else set()
        self.bus.subscribe(ch.HEARTBEAT, self.supervisor.on_heartbeat)
        if not self.ns.no_record:
            self.logger = subprocess.Popen(logger_command(self.bus.url, self.report_dir / "run.lcmlog"),
                                           preexec_fn=owned_by_launcher)
        if self.ns.foxglove is not None:
            self.viewers = foxglove_viewers(self.ns.foxglove, self.bus.url, self.key_file)
        self.watch = RunWatch(self.bus, self.ns, self.supervisor, self.logger)
        self.watch.stopping.extend(self.signals)  # a signal that came while the run was being set up
        self.monitor = (DryRunMonitor(self.bus, self.checked.frame_channel, self.ns.replay, self.checked.log_scan,
                                      self.checked.bag_inputs)
                        if self.checked.frame_channel else None)
        log.info("report folder %s; services %s", self.report_dir, [c.proc.name for c in self.children])
        log.info("run: %s", ", ".join(f"{k} {v}" for k, v in self.config.items() if v not in (None, [], "")))
        try:
            self.start_and_loop()
        except StartupFailure as exc:
            self.failure = exc
        finally:
            self.stop_everything()
        if self.failure is not None and not self.signals:
            return self.report_failure()
        status = self.finish()
        if self.signals:
            print(f"launcher: stopped early by {self.signals[0]}; the report of the frames so far is in "
                  f"{self.report_dir}", file=sys.stderr)
            return 128 + signal.Signals[self.signals[0]].value
        return status

    def on_signal(self, signum, _frame) -> None:  # Ctrl-C or SIGTERM: stop now, keep the report
        self.signals.append(signal.Signals(signum).name)
        if hasattr(self, "watch"):
            self.watch.stopping.append(self.signals[-1])

    def start_and_loop(self) -> None:
        stopping = self.watch.stopping
        if self.ns.replay is not None:  # the log stands in for the camera (and the robot's depth sensor)
            self.supervisor.start_all(self.bus, last="", should_stop=lambda: bool(stopping))
            self.player = subprocess.Popen(self.monitor.player_command(self.bus.url, self.ns.replay_speed),
                                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                           preexec_fn=owned_by_launcher)
        else:
            self.supervisor.start_all(self.bus, last="sim" if self.ns.target == "sim" else "camera",
                                      should_stop=lambda: bool(stopping))
        if self.ns.target != "sim":
            self.watch.mark_cpu()  # no simulated frames to start from: from the stack's start
        last_progress = time.monotonic()
        while not stopping and not self.ended():
            if not self.ns.quiet and time.monotonic() - last_progress >= PROGRESS_PERIOD_S:
                last_progress = time.monotonic()
                print(self.progress_line(), flush=True)
        if self.watch.cpu_marks:
            self.watch.mark_cpu()
        if stopping:  # the trial ended here (signal or target lost): count nothing the stack does after
            self.watch.metrics.closed = True
        else:  # the simulator finished: take in what is still on its way (bounded)
            deadline = time.monotonic() + DRAIN_S
            while self.bus.handle(0.05) and time.monotonic() < deadline:
                pass

    def ended(self) -> bool:
        """One turn of the loop: handles the bus, the watchdog and exits; True when the run is over."""
        if self.bus.handle(0.05):  # drain what is queued, so heartbeats are seen when they arrive (bounded)
            for _ in range(2000):
                if not self.bus.handle(0.0):
                    break
        self.supervisor.watchdog()
        if self.supervisor.poll(finished={"sim", "camera"}):
            return True
        return self.player is not None and self.player.poll() is not None

    def progress_line(self) -> str:
        tick, s = self.watch.last_tick, self.watch.metrics.summary()
        mux = ", ".join(f"{k} {v:.0%}" for k, v in s["mux_share"].items())
        if self.monitor is not None:
            position = f"frame {self.monitor.frames_seen}/{self.monitor.frames_in_log}  {self.monitor.rate_line()}"
        else:
            total = f"/{self.ns.frames}" if self.ns.target == "sim" and self.ns.frames else ""
            position = (f"frame {tick.frame_seq if tick else s['frames']}{total}  "
                        f"x{tick.real_time_factor if tick else 0.0:.1f} real time")
        return (f"[{time.monotonic() - self.t0:6.1f} s] {position}  visible {s['visible_frames']}  reward yaw "
                f"{s['immediate_reward_yaw']:.2f} pitch {s['immediate_reward_pitch']:.2f}  mux {mux}")

    def stop_everything(self) -> None:
        if len(self.watch.cpu_marks) == 1:  # ended by an exception: the end is now
            self.watch.mark_cpu()
        if self.player is not None:
            if self.player.poll() is None:
                self.player.terminate()
            self.monitor.take_player_output(self.player.communicate()[0])
        self.supervisor.stop_all()
        for viewer in self.viewers:
            viewer.terminate()
            try:
                viewer.wait(timeout=5)
            except subprocess.TimeoutExpired:
                viewer.kill()
        if self.logger is not None:
            stop_logger(self.logger, self.bus, sum(c.restarts for c in self.children), self.t0)
        if self.key_dir is not None:
            shutil.rmtree(self.key_dir, ignore_errors=True)

    def report_failure(self) -> int:
        print(f"launcher: {self.failure}", file=sys.stderr)
        for line in self.failure.log_tail:
            print(f"    {line}", file=sys.stderr)
        return 2

    def summary(self) -> dict:
        children, supervisor, bus = self.children, self.supervisor, self.bus
        return {"command": " ".join(["python -m services.launcher", *self.argv]), "config": self.config,
                "services": checkout_relative(self.checked.resolved), "wall_s": time.monotonic() - self.t0,
                "restarts": {c.proc.name: c.restarts for c in children}, "events": supervisor.events,
                "watchdog_restarts": {c.proc.name: c.watchdog_kills for c in children if c.watchdog_kills},
                "stopped_early": f"by {self.signals[0]}" if self.signals else None,
                "configuration_failures": supervisor.config_failures, "bus_auth": self.key_file is not None,
                "foreign_messages_dropped": {**supervisor.foreign, **({"launcher": bus.counters.foreign}
                                                                      if bus.counters.foreign else {})},
                "missed_messages": {**supervisor.missed, **({"launcher": dict(bus.counters.missed_by_channel)}
                                                             if bus.counters.missed else {})},
                "dry_run": self.monitor.summary() if self.monitor else None, **self.watch.summary(self.t0)}

    def finish(self) -> int:
        summary = self.summary()
        if self.ns.mcap and self.logger is not None and (self.report_dir / "run.lcmlog").is_file():
            from services.tools.to_mcap import convert

            summary["mcap"] = convert(self.report_dir / "run.lcmlog", self.report_dir / "run.mcap")
        write_report(self.report_dir, summary, self.watch.metrics)
        print_summary(self.report_dir, summary, self.config)
        return self.exit_status(summary)

    def exit_status(self, summary: dict) -> int:
        problems = []
        if self.watch.foreign_control:
            problems.append(f"the simulator obeyed SIM_CONTROL from another sender "
                            f"({'; '.join(self.watch.foreign_control[:3])}); rerun with --bus-auth")
        if summary["configuration_failures"]:
            problems.append(f"stopped by a configuration error while running (the PID kept control): "
                            f"{summary['configuration_failures']}")
        if self.ns.target == "sim" and summary["metrics"]["frames"] == 0 and not self.signals:
            problems.append(f"no frame was simulated; see {self.report_dir}/sim.log")
        if summary["dry_run"] and not self.signals:
            problems += dry_run_verdict(summary["dry_run"], self.ns.accept_damaged_log)
        for problem in problems:
            print(f"launcher: {problem}", file=sys.stderr)
        return 1 if problems else 0


def print_summary(report_dir: Path, summary: dict, config: dict) -> None:
    m = summary["metrics"]
    mux = ", ".join(f"{k} {v:.1%}" for k, v in m["mux_share"].items())
    settings = ", ".join(f"{k} {v}" for k, v in config.items()
                         if k in ("mode", "backend", "scenario", "seed", "policy", "dqn_learning", "hydro"))
    rate = rate_text(summary)
    print(f"\n== summary ({report_dir}) ==\n{settings}\nframes {m['frames']}  tracking length {m['tracking_length']}  "
          f"reward yaw {m['cumulative_reward_yaw']:.0f} pitch {m['cumulative_reward_pitch']:.0f}  "
          f"(immediate {m['immediate_reward_yaw']:.3f} / {m['immediate_reward_pitch']:.3f})\n"
          f"mux share {mux}\nrestarts {summary['restarts']}  wall {summary['wall_s']:.1f} s  {rate}")
    if summary["dry_run"]:
        d = summary["dry_run"]
        print(f"dry run, open loop (the reward is the recorded run's): played {d['frames_played']} of "
              f"{d['frames_in_log']} frames in the log, {d['frames_unanswered']} without a ROBOT_CMD; "
              f"{d['frames_per_s']:.1f} frames/s (x{d['real_time_factor']:.1f} real time); ROBOT_CMD "
              f"{d['robot_cmd_hz']:.1f} Hz, latency median {d['frame_to_cmd_latency_ms_median'] or float('nan'):.1f} ms; "
              f"mux reasons {d['mux_reasons']}" + (f"; damaged log: {d['log_damage']}" if d["log_damage"] else "")
              + (f"; from the ROS 2 bag {d['ros2_bag']['bag']}" if d.get("ros2_bag") else ""))
    print(BENCHMARK_RANKING)
    if summary["stopped_early"]:
        print(f"stopped early ({summary['stopped_early']}): the figures cover the frames run until then")
    if summary["missed_messages"]:
        print(f"messages never seen (gaps in frame_seq, per service and input channel): {summary['missed_messages']}")
    if summary["foreign_messages_dropped"]:
        print(f"foreign messages dropped (second sender, replayed or unauthenticated): "
              f"{summary['foreign_messages_dropped']}")
