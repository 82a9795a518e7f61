"""The one declarative list of processes: what the launcher starts, what each service reads and
writes. The supervisor (deploy/), the health checks and the tests read it (openpilot's process_config)."""
from __future__ import annotations

from dataclasses import dataclass

from services.runtime import channels as ch


@dataclass(frozen=True)
class Process:
    name: str
    """Service name; runs as ``python -m <module>``."""
    module: str
    """Python module to run."""
    inputs: tuple[str, ...]
    """Channels it subscribes to."""
    outputs: tuple[str, ...]
    """Channels it publishes (besides HEARTBEAT)."""
    args: tuple[str, ...] = ()
    """Arguments for running it alone (tests, one-service debugging); the launcher sets its own."""
    trigger: str | None = None
    """Input channel each message of which makes one message on every output (None: own clock)."""
    sim: bool = True
    """Started by deploy/start-sim.sh."""
    robot: bool = True
    """Started by deploy/start-robot.sh."""


PROCESSES: tuple[Process, ...] = (
    Process("camera", "services.camera", inputs=(), outputs=(ch.CAMERA_IMAGE,), sim=False),
    Process("sim", "services.sim", inputs=(ch.ROBOT_CMD, ch.SIM_CONTROL),
            outputs=(ch.ORACLE_DETECTIONS, ch.ROBOT_STATE, ch.DEPTH, ch.SIM_TICK), robot=False),
    Process("detector", "services.detector", inputs=(ch.ORACLE_DETECTIONS,), outputs=(ch.DETECTIONS, ch.TRACKS),
            args=("--backend", "oracle"), trigger=ch.ORACLE_DETECTIONS),
    Process("pid", "services.pid", inputs=(ch.TRACKS,), outputs=(ch.PID_RATE, ch.PID_SPEED), trigger=ch.TRACKS),
    Process("dqn", "services.dqn", inputs=(ch.TRACKS, ch.PID_SPEED, ch.ROBOT_CMD),
            outputs=(ch.DQN_RATE, ch.LEARNER_STATS), trigger=ch.TRACKS),
    Process("spiral", "services.spiral", inputs=(ch.TRACKS,), outputs=(ch.SPIRAL_RATE,), trigger=ch.TRACKS),
    Process("mux", "services.mux",
            inputs=(ch.TRACKS, ch.DQN_RATE, ch.PID_RATE, ch.PID_SPEED, ch.SPIRAL_RATE, ch.DEPTH),
            outputs=(ch.ROBOT_CMD, ch.MUX_STATUS), trigger=ch.TRACKS),
)


def process(name: str) -> Process:
    for p in PROCESSES:
        if p.name == name:
            return p
    raise KeyError(f"unknown process {name!r}; known: {', '.join(p.name for p in PROCESSES)}")
