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
from services.launcher.metrics import LOST_LIMIT_FRAMES, TrialMetrics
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
    lost_limit_frames: int = LOST_LIMIT_FRAMES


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
        self._speed: aquatrack.speed_cmd_t | None = None  # this frame's PID_SPEED, for the DQN after it acted

    def step(self):
        tracks = self.perceive()
        dqn_rate = self.dqn.step(tracks)[0] if self.dqn is not None else None
        cmd, status = self.actuate(tracks, dqn_rate)
        if self.dqn is not None:
            self.dqn.learn()
        return tracks, cmd, status

    def perceive(self) -> aquatrack.track_list_t:
        """First half of ``step``: the simulator's frame through the detector to TRACKS, and the PID and
        spiral search's proposals for it handed to the mux. The DQN acts on the TRACKS returned."""
        out = self.sim.outputs()
        if ch.ORACLE_DETECTIONS in out and self.cfg.detector.backend == "oracle":
            _dets, tracks = self.detector.step_detections(out[ch.ORACLE_DETECTIONS])
        else:
            _dets, tracks = self.detector.step_image(out[ch.CAMERA_IMAGE])
        self._speed, pid_rate = self.pid.step(tracks)
        self.mux.submit(ch.PID_RATE, pid_rate)
        if self.dqn is not None:
            self.dqn.on_pid(pid_rate)  # what a residual rate policy corrects (the bus's PID_RATE)
        self.mux.submit(ch.PID_SPEED, self._speed)
        self.mux.submit(ch.SPIRAL_RATE, self.spiral.step(tracks))
        self.mux.submit(ch.DEPTH, out[ch.DEPTH])
        return tracks

    def actuate(self, tracks: aquatrack.track_list_t, dqn_rate: aquatrack.rate_cmd_t | None):
        """Second half of ``step``: the mux decides ROBOT_CMD from the proposals (the DQN's, when one
        acted), the simulator executes it and advances one frame, the DQN hears PID_SPEED and the
        executed command as on the bus; returns (robot_cmd_t, mux_status_t)."""
        if dqn_rate is not None:
            self.mux.submit(ch.DQN_RATE, dqn_rate)
            self.dqn.on_speed(self._speed)
        cmd, status = self.mux.decide(tracks)
        self.sim.apply_command(cmd)
        self.sim.advance()
        if self.dqn is not None:
            self.dqn.on_executed(cmd)
        self.metrics.on_tracks(tracks)
        self.metrics.on_mux(status)
        return cmd, status

    def run(self, frames: int, stop_when_lost: bool = True) -> dict:
        for _ in range(frames):
            self.step()
            if stop_when_lost and self.metrics.tracking_length is not None:
                break
        return self.metrics.summary()

    def close(self) -> None:
        self.sim.close()
