"""Convert an lcm-log to a ROS 2 bag (storage mcap or sqlite3), readable by ``ros2 bag``, rosbags, Foxglove and
PlotJuggler without the stack.

    .venv/bin/python -m services.tools.to_rosbag runs/RUN/run.lcmlog -o runs/RUN/rosbag            # mcap
    .venv/bin/python -m services.tools.to_rosbag runs/RUN/run.lcmlog -o runs/RUN/rosbag --storage sqlite3

Every mapped LCM channel becomes the ROS 2 topics of services/ros2/mapping.py's table (types of the chosen
distro, Jazzy by default), stamped from the messages' utime, at the lcm-log's event times; /tf_static holds the
camera mount (base_link -> camera_optical), written first. A message with no ROS 2 form (a non-unit quaternion, an
unknown encoding) is counted by reason and dropped. SIM_CONTROL and LEARNER_STATS have no topic and are counted as not
mapped; packets of no aquatrack type are counted and skipped, as by to_mcap.
"""
from __future__ import annotations

import shutil
import sys
import time
from collections import Counter
from pathlib import Path

from services.ros2 import mapping
from services.ros2.types import DISTROS, Ros2Missing, typestore
from services.runtime.cli import OneLineParser, missing_file, run_tool
from services.tools.lcmlog import DecodedLog, damaged, skipped_text, unreadable

STORAGES = ("mcap", "sqlite3")
TF_STATIC = "/tf_static"


def convert(log_path: Path, out: Path, storage: str = "mcap", distro: str = "jazzy",
            conv: mapping.Ros2Conventions = mapping.CONVENTIONS) -> dict:
    """Writes the bag folder ``out``; returns the log's summary (services.tools.lcmlog) with the messages per
    topic ("topics"), the LCM messages of channels without a topic ("not_mapped") and those that have no ROS 2
    form, counted by reason ("dropped")."""
    from rosbags.convert.converter import LATCH
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore(distro)
    log, topics, not_mapped, dropped = DecodedLog(log_path), Counter(), Counter(), Counter()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(out, version=9, storage_plugin=plugin) as writer:
        connections: dict[str, object] = {}

        def write(topic: str, msgtype: str, ros, t_ns: int) -> None:
            if topic not in connections:  # /tf_static latched as ROS 2 records it (rosbags' own LATCH profile)
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store,
                                                           offered_qos_profiles=LATCH if topic == TF_STATIC else ())
            writer.write(connections[topic], t_ns, bytes(store.serialize_cdr(ros, msgtype)))
            topics[topic] += 1

        for channel, msg, t_ns in log:
            if TF_STATIC not in connections:  # the camera mount, once, before anything that is in its frame
                mount = store.types["tf2_msgs/msg/TFMessage"](transforms=[mapping.transform(
                    store, getattr(msg, "utime", t_ns // 1000), conv.body_frame, conv.camera_frame,
                    mapping.CAMERA_MOUNT_M, mapping.CAMERA_ROTATION_XYZW)])
                write(TF_STATIC, "tf2_msgs/msg/TFMessage", mount, t_ns)
            try:
                pairs = mapping.to_ros(channel, msg, store, conv)
            except mapping.MappingError as exc:  # a recorded packet with no ROS 2 form (a non-unit quaternion...)
                dropped[f"{channel}: {str(exc)[:60]}"] += 1
                continue
            if not pairs:
                not_mapped[channel] += 1
            for topic, ros in pairs:
                write(topic, mapping.TOPICS[topic].msgtype, ros, t_ns)
    return {**log.summary(), "topics": dict(topics), "not_mapped": dict(not_mapped), "dropped": dict(dropped)}


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m services.tools.to_rosbag", description=__doc__.split("\n\n")[0])
    p.add_argument("log", type=Path, help="lcm-log to convert")
    p.add_argument("-o", "--out", type=Path, default=None,
                   help="bag folder to write, which must not exist (default: LOG without its suffix, plus _rosbag)")
    p.add_argument("--storage", choices=STORAGES, default="mcap", help="the bag's storage plugin")
    p.add_argument("--distro", choices=DISTROS, default="jazzy", help="ROS 2 distribution of the message types")
    ns = p.parse_args(argv)
    if not ns.log.is_file():
        print(f"to_rosbag: {missing_file(ns.log)}", file=sys.stderr)
        return 2
    out = ns.out or ns.log.with_name(ns.log.stem + "_rosbag")
    if out.exists():
        print(f"to_rosbag: {out} exists; a bag is written into a new folder", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        result = convert(ns.log, out, ns.storage, ns.distro)
    except Ros2Missing as exc:
        print(f"to_rosbag: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:  # not an lcm-log at all
        shutil.rmtree(out, ignore_errors=True)
        print(f"to_rosbag: {ns.log}: cannot read as an lcm-log ({exc})", file=sys.stderr)
        return 2
    if unreadable(ns.log, result):
        shutil.rmtree(out, ignore_errors=True)
        print(f"to_rosbag: {unreadable(ns.log, result)}", file=sys.stderr)
        return 2
    skipped = ", ".join(f"{c}: {n}" for c, n in sorted(result["not_mapped"].items())) or "none"
    print(f"{out} ({ns.storage}, ROS 2 {ns.distro}): {sum(result['topics'].values())} messages on "
          f"{len(result['topics'])} topics from {sum(result['channels'].values())} LCM messages; channels without a "
          f"topic: {skipped}; {skipped_text(result['skipped_channels'])}; "
          + (f"dropped without a ROS 2 form: {result['dropped']}; " if result["dropped"] else "")
          + f"{time.perf_counter() - t0:.1f} s")
    if damaged(ns.log, result):
        print(f"to_rosbag: {damaged(ns.log, result)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "to_rosbag"))
