"""A ROS 2 bag into the stack: ``deploy/start-robot.sh --dry-run BAG`` takes a bag of either storage as it takes
an lcm-log (its camera, odometry and depth topics), resizes frames of another size to the camera's and says so,
drops a malformed message with a count, and refuses in one line a bag it cannot take. The bags are made with
rosbags' writer from a simulator run's rendered frames and states."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from services.ros2 import mapping
from services.ros2.types import typestore
from services.runtime import channels as ch
from services.tools import from_rosbag, to_rosbag
from tests.conftest import ROOT
from tests.services.tools.test_to_mcap import lcm_counts

STORE = typestore("jazzy")


def run(cmd, timeout=240):
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def cnn_log(tmp_path_factory):
    """A short main-job run with rendered frames (the CNN backend): JPEG frames, states and depth."""
    if not os.environ.get("AQUATRACK_ISOLATED"):
        pytest.fail("run inside deploy/isolated-bus.sh (the README's test command does)")
    out = tmp_path_factory.mktemp("runs") / "cnn"
    res = run([sys.executable, "-m", "services.launcher", "--frames", "60", "--backend", "cnn", "--quiet",
               "--report-dir", str(out)])
    assert res.returncode == 0, res.stdout + res.stderr
    return out / "run.lcmlog"


def dry_run(bag, tmp_path, *extra):
    res = run([str(ROOT / "deploy" / "start-robot.sh"), "--dry-run", str(bag), "--replay-speed", "0", *extra,
               "--no-record", "--quiet", "--report-dir", str(tmp_path / "dry")])
    summary = tmp_path / "dry" / "summary.json"
    return res, json.loads(summary.read_text()) if summary.is_file() else None


def resized_bag(log, path, malformed_at: int | None = None):
    """An sqlite3 bag of the log's frames at 640 x 480 as rgb8 sensor_msgs/Image (one cut short, if asked),
    with its states as Odometry and depth as FluidPressure."""
    _counts, events = lcm_counts(log)
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conns = {t: writer.add_connection(t, mapping.TOPICS[t].msgtype, typestore=STORE)
                 for t in ("/camera/image_raw", "/odom", "/depth/pressure")}
        frames = 0
        for channel, msg in events:
            if channel == ch.CAMERA_IMAGE:
                rgb = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width, 3)  # rgb8 frames
                big = cv2.resize(rgb, (640, 480))
                data = big.ravel()[:-7] if frames == malformed_at else big.ravel()
                ros = STORE.types["sensor_msgs/msg/Image"](header=mapping.header(STORE, msg.utime, "camera_optical"),
                                                           height=480, width=640, encoding="rgb8", is_bigendian=0,
                                                           step=640 * 3, data=data)
                writer.write(conns["/camera/image_raw"], msg.utime * 1000, bytes(STORE.serialize_cdr(ros, ros.__msgtype__)))
                frames += 1
            elif channel in (ch.ROBOT_STATE, ch.DEPTH):
                for topic, ros in mapping.to_ros(channel, msg, STORE):
                    if topic in conns:
                        writer.write(conns[topic], msg.utime * 1000, bytes(STORE.serialize_cdr(ros, ros.__msgtype__)))
    return frames


def test_a_bag_of_the_runs_frames_is_dry_run_and_every_frame_answered(cnn_log, tmp_path):
    counts, _ = lcm_counts(cnn_log)
    to_rosbag.convert(cnn_log, tmp_path / "bag")  # mcap storage, JPEG as CompressedImage
    res, summary = dry_run(tmp_path / "bag", tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    dry = summary["dry_run"]
    assert dry["frames_in_log"] == dry["frames_played"] == dry["frames_seen"] == counts[ch.CAMERA_IMAGE] == 60
    assert dry["frames_unanswered"] == 0
    assert dry["ros2_bag"]["written"] == {ch.CAMERA_IMAGE: 60, ch.ROBOT_STATE: 60, ch.DEPTH: 60}
    assert dry["ros2_bag"]["camera_topic"] == "/camera/image_raw" and "from the ROS 2 bag" in res.stdout  # rgb8 frames


def test_a_bag_at_another_size_is_resized_and_a_malformed_frame_dropped(cnn_log, tmp_path):
    frames = resized_bag(cnn_log, tmp_path / "big", malformed_at=10)
    res, summary = dry_run(tmp_path / "big" / "big.db3", tmp_path)  # the sqlite3 file itself: its folder is read
    assert res.returncode == 0, res.stdout + res.stderr
    dry = summary["dry_run"]
    assert dry["frames_played"] == dry["frames_seen"] == frames - 1 and dry["frames_unanswered"] == 0
    assert dry["ros2_bag"]["resized_from"] == {"640 x 480": frames - 1}
    assert dry["ros2_bag"]["dropped"] == {"/camera/image_raw": 1}
    assert "resized to 320 x 240" in (tmp_path / "dry" / "summary.md").read_text()


def test_bags_the_stack_cannot_take_are_refused_in_one_line(cnn_log, tmp_path):
    to_rosbag.convert(cnn_log, tmp_path / "bag")
    res, _ = dry_run(tmp_path / "bag", tmp_path, "--bag-camera-topic", "/front/image")
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "no camera topic /front/image" in res.stderr
    with Writer(tmp_path / "depthimg", version=9) as writer:
        conn = writer.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=STORE)
        ros = STORE.types["sensor_msgs/msg/Image"](header=mapping.header(STORE, 1, "c"), height=2, width=2,
                                                   encoding="16UC1", is_bigendian=0, step=4, data=np.zeros(8, np.uint8))
        writer.write(conn, 1000, bytes(STORE.serialize_cdr(ros, ros.__msgtype__)))
    with pytest.raises(from_rosbag.BagError, match="encoding '16UC1'"):
        from_rosbag.convert(tmp_path / "depthimg", tmp_path / "x.lcmlog")
    fake = tmp_path / "run.mcap"
    fake.write_bytes(b"not a bag at all")
    r = run([sys.executable, "-m", "services.tools.from_rosbag", str(fake), "-o", str(tmp_path / "y.lcmlog")])
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not a readable ROS 2 bag" in r.stderr


@pytest.mark.parametrize("args, says", [(["--ros2-in"], "use it with --ros2-bridge"),
                                         (["--ros2-bridge", "--ros2-in"], "on the robot, without --replay")])
def test_the_bridges_input_side_only_where_a_driver_publishes(args, says):
    r = run([sys.executable, "-m", "services.launcher", *args, "--frames", "10"])
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and says in r.stderr, r.stderr
