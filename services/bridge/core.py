"""The bridge's pure core: its configuration and the gate every ROS 2 input passes before it becomes an LCM
message (mapped by services/ros2/mapping.py, then checked as the bus checks every input: finite, in range,
newer than the last of its topic, not older than ``max_age_s`` against the bridge's clock). The bridge may
publish on LCM only INPUT_CHANNELS, never a command or any channel the mux owns."""
from __future__ import annotations

from dataclasses import dataclass

from services.ros2 import mapping
from services.ros2.types import DISTROS
from services.runtime import channels as ch
from services.runtime.config import param
from services.runtime.validate import first_non_finite, first_out_of_range

INPUT_CHANNELS = (ch.CAMERA_IMAGE, ch.ROBOT_STATE, ch.DEPTH)
"""The only LCM channels the bridge publishes (a ROS 2 driver's camera, state and depth); never ROBOT_CMD,
a proposal, MUX_STATUS or SIM_CONTROL."""
OUT_DEFAULT = (ch.ROBOT_CMD, ch.TRACKS, ch.ROBOT_STATE)


@dataclass(frozen=True)
class BridgeConfig:
    out_channels: tuple[str, ...] = param(OUT_DEFAULT, "LCM channels published on ROS 2, on their topics of "
                                                        "services/ros2/mapping.py's table; with --ros-in, those it "
                                                        "takes in are not sent back out (they came from ROS 2)")
    ros_in: bool = param(False, "also take a ROS 2 driver's camera, odometry and depth topics into CAMERA_IMAGE, "
                                "ROBOT_STATE and DEPTH (off: the bridge publishes nothing on LCM)")
    camera_topic: str = param("/camera/image_raw", "ROS 2 camera topic read with --ros-in")
    camera_compressed: bool = param(False, "the camera topic carries sensor_msgs/CompressedImage (else Image)")
    state_topic: str = param("/odom", "nav_msgs/Odometry topic read with --ros-in")
    depth_topic: str = param("/depth/pressure", "sensor_msgs/FluidPressure topic read with --ros-in")
    in_reliability: str = param("best_effort", "QoS reliability of the topics read (ROS 2's sensor-data profile: "
                                               "best effort)", choices=("best_effort", "reliable"))
    in_depth: int = param(5, "QoS history depth of the topics read [messages]", minimum=1)
    out_depth: int = param(10, "QoS history depth of the topics written (reliable, keep last) [messages]", minimum=1)
    max_age_s: float = param(1.0, "an input stamped longer ago (or further ahead) than this on the bridge's wall "
                                  "clock is dropped; 0: no age check (a driver on simulated time) [s]", minimum=0.0)
    distro: str = param("jazzy", "ROS 2 distribution of the message types", choices=DISTROS)
    domain_id: int = param(0, "DDS domain (ROS_DOMAIN_ID)", minimum=0)


def input_topics(cfg: BridgeConfig) -> dict[str, tuple[str, str]]:
    """ROS 2 topic -> (message type, LCM channel) of the inputs the bridge reads."""
    camera = "sensor_msgs/msg/CompressedImage" if cfg.camera_compressed else "sensor_msgs/msg/Image"
    return {cfg.camera_topic: (camera, ch.CAMERA_IMAGE), cfg.state_topic: ("nav_msgs/msg/Odometry", ch.ROBOT_STATE),
            cfg.depth_topic: ("sensor_msgs/msg/FluidPressure", ch.DEPTH)}


def out_channels(cfg: BridgeConfig) -> tuple[str, ...]:
    """The LCM channels sent out: with ros_in, not the inputs (no loop through the bridge's own topics)."""
    return tuple(c for c in cfg.out_channels if not (cfg.ros_in and c in INPUT_CHANNELS))


def check_config(cfg: BridgeConfig) -> None:
    """ValueError (one line) for a configuration the bridge refuses."""
    unknown = [c for c in cfg.out_channels if c not in {t.channel for t in mapping.TOPICS.values()}]
    if unknown:
        raise ValueError(f"--out-channels: {', '.join(unknown)} have no ROS 2 topic")
    commands = [t for t in input_topics(cfg) if t in mapping.COMMAND_TOPICS]
    if commands:
        raise ValueError(f"{', '.join(commands)}: a command topic is never an input of the stack")


class InputGate:
    """ROS 2 input -> the LCM message to publish, or None with the reason counted (``dropped``)."""

    def __init__(self, cfg: BridgeConfig, conv: mapping.Ros2Conventions = mapping.CONVENTIONS):
        self.cfg, self.conv = cfg, conv
        self.topics = input_topics(cfg)
        self.last_utime: dict[str, int] = {}
        self.frames = 0
        self.dropped: dict[str, int] = {}
        self.resized = 0

    def take(self, topic: str, ros, now_us: int):
        """The LCM (channel, message) of ``ros`` on ``topic`` at the bridge's wall time ``now_us``, or None."""
        _msgtype, channel = self.topics[topic]
        try:
            if channel == ch.CAMERA_IMAGE:
                msg, resized = mapping.fit_image(mapping.image_from_ros(ros, self.frames), self.conv.camera.width_px,
                                                 self.conv.camera.height_px)
            elif channel == ch.ROBOT_STATE:
                msg, resized = mapping.state_from_odometry(ros), False
            else:
                msg, resized = mapping.depth_from_pressure(ros, self.conv), False
        except mapping.MappingError as exc:
            return self._drop(topic, str(exc))
        why = first_non_finite(msg) or first_out_of_range(msg)
        if why is not None:
            return self._drop(topic, why)
        if msg.utime <= self.last_utime.get(topic, -1):
            return self._drop(topic, "stamp not after the last one")
        if self.cfg.max_age_s and now_us - msg.utime > self.cfg.max_age_s * 1e6:
            return self._drop(topic, f"stale: stamped {(now_us - msg.utime) / 1e6:.2f} s ago")
        if self.cfg.max_age_s and msg.utime - now_us > self.cfg.max_age_s * 1e6:  # else it would block what follows
            return self._drop(topic, f"from the future: stamped {(msg.utime - now_us) / 1e6:.2f} s ahead")
        self.last_utime[topic] = msg.utime
        if channel == ch.CAMERA_IMAGE:
            self.frames += 1
            self.resized += resized
        return channel, msg

    def _drop(self, topic: str, why: str):
        key = f"{topic}: {why.split(':')[0]}"
        self.dropped[key] = self.dropped.get(key, 0) + 1
        return None
