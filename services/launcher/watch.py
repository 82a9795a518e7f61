"""The launcher's view of a run on the bus: the trial's metrics from TRACKS and MUX_STATUS, the
simulator's ticks, the lost-target policy (--on-lost), SIM_CONTROL from other senders, and the CPU the
run's processes spend from its first frame to its end."""
from __future__ import annotations

import argparse
import logging
import subprocess
import time

import aquatrack
from services.launcher.lost_target import lost_beyond_recovery_now, reset_seed
from services.launcher.metrics import TrialMetrics
from services.launcher.report import cpu_report
from services.launcher.supervisor import Supervisor, cpu_seconds
from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.freshness import FrameOrder

log = logging.getLogger("aquatrack.launcher")


class RunWatch:
    def __init__(self, bus: Bus, ns: argparse.Namespace, supervisor: Supervisor, logger: subprocess.Popen | None):
        self.bus, self.ns, self.supervisor, self.logger = bus, ns, supervisor, logger
        self.metrics = TrialMetrics(lost_limit_frames=ns.lost_limit_frames)
        self.stopping: list[str] = []
        """Why the run is to stop now (a signal's name, the target lost with --on-lost stop)."""
        self.resets: list[int] = []
        """Frames at which the scenario was reset (--on-lost reset)."""
        self.foreign_control: list[str] = []
        self.first_tick = self.last_tick = None
        self.tick_times = [0.0, 0.0]
        """Monotonic times of the first and the last SIM_TICK."""
        self.cpu_marks: list[tuple[float, dict[str, float]]] = []
        """(monotonic time, CPU seconds of each process so far) at the run's first frame and at its end."""
        self.tracks_order = FrameOrder()  # forged or repeated TRACKS are not counted as frames
        bus.subscribe(ch.TRACKS, self.on_tracks)
        bus.subscribe(ch.MUX_STATUS, self.metrics.on_mux)
        bus.subscribe(ch.SIM_TICK, self.on_tick)
        bus.subscribe(ch.SIM_CONTROL, self.on_control, one_sender=False)

    def on_tracks(self, msg) -> None:
        self.tracks_order.check(msg.frame_seq, msg.utime, time.monotonic())  # InputError: the bus drops, counts
        self.metrics.on_tracks(msg)
        ns = self.ns
        if ns.target == "sim" and lost_beyond_recovery_now(self.metrics) and ns.on_lost != "continue":
            if ns.on_lost == "stop":
                self.stopping.append("target lost")
                return
            reset = aquatrack.sim_control_t()
            reset.utime, reset.command = msg.utime, aquatrack.sim_control_t.COMMAND_RESET
            reset.seed = reset_seed(ns.seed, len(self.resets))
            self.bus.publish(ch.SIM_CONTROL, reset)
            self.resets.append(msg.frame_seq)
            log.info("target lost beyond recovery at frame %d: scenario reset", msg.frame_seq)

    def on_tick(self, msg) -> None:
        """The simulator's last tick only is kept: memory stays flat over any run length."""
        now = time.monotonic()
        if self.first_tick is None:
            self.mark_cpu()
            self.first_tick, self.tick_times[0] = msg, now
        self.last_tick, self.tick_times[1] = msg, now

    def on_control(self, msg) -> None:
        """Every authentic SIM_CONTROL; the launcher is its only legitimate sender."""
        if msg.sender_id != self.bus.sender_id:
            self.foreign_control.append(f"command {msg.command} from sender {msg.sender_id:x}")
            log.warning("SIM_CONTROL %s: not sent by this launcher", self.foreign_control[-1])

    def mark_cpu(self) -> None:
        cpu = self.supervisor.sample_cpu(force=True)
        if self.logger is not None:
            cpu["lcm-logger"] = cpu_seconds(self.logger.pid) or 0.0
        cpu["launcher"] = time.process_time()
        self.cpu_marks.append((time.monotonic(), cpu))

    def summary(self, t0: float) -> dict:
        """The run's figures from the bus, for summary.json (t0: the launcher's start, monotonic)."""
        tick, first = self.last_tick, self.first_tick
        running_s = self.tick_times[1] - self.tick_times[0]
        return {"metrics": self.metrics.summary(), "scenario_resets_at_frames": self.resets,
                "lockstep_timeouts": tick.lockstep_timeouts if tick else None,
                "frames_simulated": tick.frame_seq + 1 if tick else 0,
                "frames_per_s": (tick.frame_seq + 1) / (time.monotonic() - t0) if tick else 0.0,
                # from the first frame to the end, without the stack's start (process starts, imports)
                "frames_per_s_running": (tick.frame_seq - first.frame_seq) / running_s if tick and running_s > 0 else None,
                "foreign_sim_control": self.foreign_control, "cpu": cpu_report(self.cpu_marks)}
