"""The one channel registry: every LCM channel with its message type, expected rate and owner.

Services, the launcher (its supervisor reads HEARTBEAT), the tools and the replay harness read channel names here
(openpilot's ``cereal/services.py``). A channel's type is what the bus decodes its packets with.
"""
from __future__ import annotations

from dataclasses import dataclass

import aquatrack


@dataclass(frozen=True)
class Channel:
    name: str
    """LCM channel name."""
    msg_type: type
    """lcm-gen class of its messages."""
    rate_hz: float
    """Expected publish rate [Hz]; 0 for on-demand channels."""
    owner: str
    """Service that publishes it (``a|b`` where either may, e.g. camera or simulator)."""
    signed: bool = False
    """Command or control: messages carry sender id, sequence number and auth tag, and receivers
    accept one sender at a time (services/runtime/bus.py)."""


CAMERA_IMAGE = "CAMERA_IMAGE"
ORACLE_DETECTIONS = "ORACLE_DETECTIONS"
DETECTIONS = "DETECTIONS"
TRACKS = "TRACKS"
PID_RATE = "PID_RATE"
PID_SPEED = "PID_SPEED"
DQN_RATE = "DQN_RATE"
SPIRAL_RATE = "SPIRAL_RATE"
ROBOT_CMD = "ROBOT_CMD"
MUX_STATUS = "MUX_STATUS"
ROBOT_STATE = "ROBOT_STATE"
DEPTH = "DEPTH"
SIM_CONTROL = "SIM_CONTROL"
SIM_TICK = "SIM_TICK"
HEARTBEAT = "HEARTBEAT"
LEARNER_STATS = "LEARNER_STATS"

FRAME_RATE_HZ = 25.0
"""Default camera / control rate [Hz] (the paper's pipeline and the simulator's default)."""
BLOCK_FRAMES = round(10.0 * FRAME_RATE_HZ)
"""Frames per block of the reward's block means (the launcher's report plot, TensorBoard scalars)."""
TRIAL_FRAMES = round(180.0 * FRAME_RATE_HZ)
"""Frames of a run or trial that names no length: 3 minutes of simulated time."""

CHANNELS: dict[str, Channel] = {
    c.name: c
    for c in (
        Channel(CAMERA_IMAGE, aquatrack.image_t, FRAME_RATE_HZ, "camera|sim"),
        Channel(ORACLE_DETECTIONS, aquatrack.detection_list_t, FRAME_RATE_HZ, "sim"),
        Channel(DETECTIONS, aquatrack.detection_list_t, FRAME_RATE_HZ, "detector"),
        Channel(TRACKS, aquatrack.track_list_t, FRAME_RATE_HZ, "detector"),
        Channel(PID_RATE, aquatrack.rate_cmd_t, FRAME_RATE_HZ, "pid", signed=True),
        Channel(PID_SPEED, aquatrack.speed_cmd_t, FRAME_RATE_HZ, "pid"),
        Channel(DQN_RATE, aquatrack.rate_cmd_t, FRAME_RATE_HZ, "dqn", signed=True),
        Channel(SPIRAL_RATE, aquatrack.rate_cmd_t, FRAME_RATE_HZ, "spiral", signed=True),
        Channel(ROBOT_CMD, aquatrack.robot_cmd_t, FRAME_RATE_HZ, "mux", signed=True),
        Channel(MUX_STATUS, aquatrack.mux_status_t, FRAME_RATE_HZ, "mux"),
        Channel(ROBOT_STATE, aquatrack.robot_state_t, FRAME_RATE_HZ, "sim|robot"),
        Channel(DEPTH, aquatrack.depth_t, FRAME_RATE_HZ, "sim|robot"),
        Channel(SIM_CONTROL, aquatrack.sim_control_t, 0.0, "launcher", signed=True),
        Channel(SIM_TICK, aquatrack.sim_tick_t, FRAME_RATE_HZ, "sim"),
        Channel(HEARTBEAT, aquatrack.heartbeat_t, 1.0, "every service"),
        Channel(LEARNER_STATS, aquatrack.learner_stats_t, FRAME_RATE_HZ, "dqn"),
    )
}

MESSAGE_TYPES: dict[bytes, type] = {
    getattr(aquatrack, name)._get_packed_fingerprint(): getattr(aquatrack, name)
    for name in dir(aquatrack)
    if name.endswith("_t") and hasattr(getattr(aquatrack, name), "_get_packed_fingerprint")
}
"""Every aquatrack type by its packed fingerprint (the first 8 bytes of an encoded message)."""


def channel(name: str) -> Channel:
    """The registry entry of ``name``; a clear error listing the known channels otherwise."""
    try:
        return CHANNELS[name]
    except KeyError:
        raise KeyError(f"unknown channel {name!r}; known: {', '.join(sorted(CHANNELS))}") from None


def decode_any(data: bytes):
    """Decodes a packet of any aquatrack type by its fingerprint; ValueError if none matches."""
    msg_type = MESSAGE_TYPES.get(bytes(data[:8]))
    if msg_type is None:
        raise ValueError("packet matches no aquatrack type")
    return msg_type.decode(data)
