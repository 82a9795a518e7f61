"""Convert a ROS 2 bag (a folder with metadata.yaml in either storage, or one .mcap / .db3 file) into an lcm-log
of the stack's inputs: the camera topic into CAMERA_IMAGE (at the camera's configured size: other sizes are
resized, and counted), the depth topic (sensor_msgs/FluidPressure) into DEPTH and the state topic
(nav_msgs/Odometry) into ROBOT_STATE, through services/ros2/mapping.py. The robot dry run
(``deploy/start-robot.sh --dry-run BAG``) plays the result as it plays a recorded lcm-log.

    .venv/bin/python -m services.tools.from_rosbag BAG -o inputs.lcmlog [--camera-topic T] [--depth-topic T]

A bag with none of the named topics, or whose first camera message has an encoding the stack does not read,
is refused in one line (exit 2); a malformed message later on is counted and dropped. Definitions travel in
the bag (rosbags' AnyReader): nothing is registered but vision_msgs.
"""
from __future__ import annotations

import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import lcm

from services.ros2 import mapping
from services.ros2.types import Ros2Missing
from services.runtime import channels as ch
from services.runtime.cli import OneLineParser, missing_file, run_tool
from sim.params import CameraParams

CAMERA_TOPICS = ("/camera/image_raw/compressed", "/camera/image_raw")
"""Camera topics tried in this order when none is named (the mapping's own names)."""
DEPTH_TOPIC, STATE_TOPIC = "/depth/pressure", "/odom"
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


class BagError(ValueError):
    """A bag the stack cannot take; the message is the one line to print."""


@dataclass
class BagInputs:
    """What a conversion took from a bag: frames per channel, the camera topic, resizing and drops."""

    bag: str
    camera_topic: str
    written: Counter = field(default_factory=Counter)
    """LCM messages written per channel."""
    dropped: Counter = field(default_factory=Counter)
    """Messages dropped per topic (malformed, an unreadable encoding), with ``reasons``."""
    reasons: Counter = field(default_factory=Counter)
    resized_from: Counter = field(default_factory=Counter)
    """Frames resized to the camera's size, per original 'W x H'."""
    size: tuple[int, int] = (0, 0)

    def line(self) -> str:
        return bag_line(self.summary())

    def summary(self) -> dict:
        return {"bag": self.bag, "camera_topic": self.camera_topic, "written": dict(self.written),
                "dropped": dict(self.dropped), "reasons": dict(self.reasons), "resized_from": dict(self.resized_from),
                "size": list(self.size)}


def bag_line(s: dict) -> str:
    """One line of what a conversion took (BagInputs.summary())."""
    written, size = s["written"], s["size"]
    resized = (f"; {sum(s['resized_from'].values())} frames resized to {size[0]} x {size[1]} (from "
               + ", ".join(f"{k}: {n}" for k, n in s["resized_from"].items()) + ")") if s["resized_from"] else ""
    top = sorted(s["reasons"].items(), key=lambda kv: -kv[1])[:3]
    dropped = (f"; dropped {sum(s['dropped'].values())} malformed (" + "; ".join(f"{r}: {n}" for r, n in top) + ")"
               ) if s["dropped"] else ""
    return (f"ROS 2 bag {s['bag']}: {written.get(ch.CAMERA_IMAGE, 0)} frames of {s['camera_topic']}, "
            f"{written.get(ch.DEPTH, 0)} depth, {written.get(ch.ROBOT_STATE, 0)} states{resized}{dropped}")


def is_bag(path: Path) -> bool:
    """A ROS 2 bag by its shape: a folder with metadata.yaml, or an .mcap or .db3 file."""
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or (path.is_file() and path.suffix in (".mcap", ".db3"))


def _reader(path: Path):
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:
        raise Ros2Missing("ROS 2 bags need the rosbags package: pip install -e '.[ros2]'") from None
    return AnyReader([path])


def convert(bag: Path, out: Path, camera_topic: str | None = None, depth_topic: str = DEPTH_TOPIC,
            state_topic: str = STATE_TOPIC, camera: CameraParams = CameraParams()) -> BagInputs:
    """Writes the lcm-log ``out``; BagError (before writing) for a bag the stack cannot take."""
    if bag.suffix == ".db3" and (bag.parent / "metadata.yaml").is_file():
        bag = bag.parent  # a sqlite3 bag's file: its folder holds the metadata rosbags reads
    try:
        reader = _reader(bag)
        reader.open()
    except Ros2Missing:
        raise
    except Exception as exc:  # rosbags raises its own errors for a foreign or damaged file
        hint = " (a run's run.mcap is the Foxglove export: dry-run its run.lcmlog)" if bag.suffix == ".mcap" else ""
        raise BagError(f"dry run: {bag}: not a readable ROS 2 bag ({exc}){hint}") from None
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        wanted = [camera_topic] if camera_topic else list(CAMERA_TOPICS)
        found = next((t for t in wanted if t in topics), None)
        if found is None or topics[found] not in IMAGE_TYPES:
            raise BagError(f"dry run: {bag} has no camera topic {' or '.join(wanted)} of type Image or "
                           f"CompressedImage; its topics: {', '.join(f'{t} ({m})' for t, m in sorted(topics.items())) or 'none'}")
        inputs = BagInputs(str(bag), found, size=(camera.width_px, camera.height_px))
        chosen = {found: ch.CAMERA_IMAGE, depth_topic: ch.DEPTH, state_topic: ch.ROBOT_STATE}
        connections = [c for c in reader.connections if c.topic in chosen]
        _check_first_frame(reader, [c for c in connections if c.topic == found], bag)
        log = lcm.EventLog(str(out), "w", overwrite=True)
        try:
            for conn, t_ns, raw in reader.messages(connections=connections):
                channel = chosen[conn.topic]
                try:
                    msg = _lcm_message(channel, reader.deserialize(raw, conn.msgtype), inputs, camera)
                except Exception as exc:  # a malformed message: CDR that does not decode, or a MappingError
                    inputs.dropped[conn.topic] += 1
                    inputs.reasons[f"{conn.topic}: {str(exc).splitlines()[0][:80]}"] += 1
                    continue
                log.write_event(t_ns // 1000, channel, msg.encode())
                inputs.written[channel] += 1
        finally:
            log.close()
    finally:
        reader.close()
    return inputs


def _check_first_frame(reader, connections, bag: Path) -> None:
    for conn, _t, raw in reader.messages(connections=connections):
        try:
            mapping.image_from_ros(reader.deserialize(raw, conn.msgtype), 0)
        except mapping.MappingError as exc:
            raise BagError(f"dry run: {bag}: {conn.topic}: {exc}") from None
        except Exception as exc:
            raise BagError(f"dry run: {bag}: {conn.topic}: its first message does not decode ({exc})") from None
        return


def _lcm_message(channel: str, ros, inputs: BagInputs, camera: CameraParams):
    if channel == ch.CAMERA_IMAGE:
        frame = mapping.image_from_ros(ros, inputs.written[ch.CAMERA_IMAGE])
        original = f"{frame.width} x {frame.height}"
        frame, resized = mapping.fit_image(frame, camera.width_px, camera.height_px)
        if resized:
            inputs.resized_from[original] += 1
        return frame
    if channel == ch.DEPTH:
        return mapping.depth_from_pressure(ros)
    return mapping.state_from_odometry(ros)


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m services.tools.from_rosbag", description=__doc__.split("\n\n")[0])
    p.add_argument("bag", type=Path, help="ROS 2 bag: a folder with metadata.yaml, or an .mcap / .db3 file")
    p.add_argument("-o", "--out", type=Path, required=True, help="lcm-log to write")
    p.add_argument("--camera-topic", default=None,
                   help=f"sensor_msgs Image or CompressedImage topic (default: the first of {', '.join(CAMERA_TOPICS)})")
    p.add_argument("--depth-topic", default=DEPTH_TOPIC, help="sensor_msgs/FluidPressure topic")
    p.add_argument("--state-topic", default=STATE_TOPIC, help="nav_msgs/Odometry topic")
    ns = p.parse_args(argv)
    if not ns.bag.exists():
        print(f"from_rosbag: {missing_file(ns.bag)}", file=sys.stderr)
        return 2
    try:
        inputs = convert(ns.bag, ns.out, ns.camera_topic, ns.depth_topic, ns.state_topic)
    except (BagError, Ros2Missing) as exc:
        print(f"from_rosbag: {str(exc).removeprefix('dry run: ')}", file=sys.stderr)
        return 2
    print(f"{ns.out}: {inputs.line()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "from_rosbag"))
