"""The same cores as the services, wired in one process in lockstep, without a bus: the baseline the
pipeline benchmark measures the bus stack against, and a quick loop for tuning gains.

Per frame k the order is the one the bus gives in lockstep: the simulator's frame k goes to the
detector; its TRACKS k go to the PID, the spiral search and the DQN (which already holds PID_SPEED and
ROBOT_CMD of frame k-1); the mux decides ROBOT_CMD k from their outputs; the simulator applies it and
steps. The bus-based stack (services.launcher) runs exactly these cores.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import aquatrack
from services.detector.core import DetectorConfig, DetectorCore
from services.detector.sort import SortConfig
from services.dqn.agent import DqnConfig
from services.dqn.core import ROBOT_DQN_DEFAULTS, ControllerConfig, DqnCore
from services.dqn.reward import RewardConfig
from services.launcher.metrics import TrialMetrics
from services.mux.core import MuxConfig, MuxCore
from services.pid.core import PidConfig, PidCore
from services.runtime import channels as ch
from services.spiral.core import SpiralConfig, SpiralCore
from sim.core import SimCore, WorldParams


@dataclass
class StackConfig:
    world: WorldParams = field(default_factory=WorldParams)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    sort: SortConfig = field(default_factory=SortConfig)
    pid: PidConfig = field(default_factory=PidConfig)
    spiral: SpiralConfig = field(default_factory=SpiralConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    dqn: DqnConfig = field(default_factory=lambda: DqnConfig(**ROBOT_DQN_DEFAULTS))  # as the service
    reward: RewardConfig = field(default_factory=RewardConfig)
    mux: MuxConfig = field(default_factory=MuxConfig)
    lost_limit_frames: int = 250


class InProcessStack:
    def __init__(self, cfg: StackConfig, dqn_core: DqnCore | None = None, detector=None):
        self.cfg = cfg
        self.sim = SimCore(cfg.world)
        self.detector = DetectorCore(cfg.detector, cfg.sort, detector)
        self.pid = PidCore(cfg.pid)
        self.spiral = SpiralCore(cfg.spiral)
        self.dqn = dqn_core if dqn_core is not None else (
            None if cfg.mux.mode == "pid_only" else DqnCore(cfg.controller, cfg.dqn, cfg.reward))
        self.mux = MuxCore(cfg.mux)
        self.metrics = TrialMetrics(lost_limit_frames=cfg.lost_limit_frames)
        self.stats: list[aquatrack.learner_stats_t] = []

    def step(self):
        out = self.sim.outputs()
        if ch.ORACLE_DETECTIONS in out and self.cfg.detector.backend == "oracle":
            _dets, tracks = self.detector.step_detections(out[ch.ORACLE_DETECTIONS])
        else:
            _dets, tracks = self.detector.step_image(out[ch.CAMERA_IMAGE])
        t_s = tracks.utime * 1e-6
        speed, pid_rate = self.pid.step(tracks, t_s)
        spiral_rate = self.spiral.step(tracks, t_s)
        if self.dqn is not None:
            dqn_rate, stats = self.dqn.step(tracks)
            self.mux.submit(ch.DQN_RATE, dqn_rate)
            self.stats.append(stats)
            self.dqn.on_speed(speed)
        self.mux.submit(ch.PID_RATE, pid_rate)
        self.mux.submit(ch.PID_SPEED, speed)
        self.mux.submit(ch.SPIRAL_RATE, spiral_rate)
        self.mux.submit(ch.DEPTH, out[ch.DEPTH])
        cmd, status = self.mux.decide(tracks)
        self.sim.apply_command(cmd)
        self.sim.advance()
        if self.dqn is not None:
            self.dqn.on_executed(cmd)
            self.dqn.learn()
        self.metrics.on_tracks(tracks)
        self.metrics.on_mux(status)
        return tracks, cmd, status

    def run(self, frames: int, stop_when_lost: bool = True) -> dict:
        for _ in range(frames):
            self.step()
            if stop_when_lost and self.metrics.tracking_length is not None:
                break
        return self.metrics.summary()

    def close(self) -> None:
        self.sim.close()
