"""lcm-log -> ROS 2 bag, read back with rosbags' AnyReader (the definitions travel in the bag, nothing
registered): per topic the log's count, and the target box and stamp of every TRACKS frame equal."""
from __future__ import annotations

import subprocess
import sys
from collections import Counter

import pytest
from rosbags.highlevel import AnyReader

from services.ros2 import mapping
from services.runtime import channels as ch
from services.tools.to_rosbag import convert
from tests.conftest import ROOT
from tests.replay.harness import LOGS
from tests.services.tools.test_to_mcap import lcm_counts

TOPICS_PER_MESSAGE = {ch.CAMERA_IMAGE: ("image", "/camera/camera_info"), ch.ROBOT_STATE: ("/odom", "/imu", "/tf"),
                      ch.TRACKS: ("/tracks", "/tracks/target")}


def read_bag(path):
    with AnyReader([path]) as reader:
        return [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_run_as_a_ros2_bag_has_the_logs_counts_boxes_and_stamps(tmp_path, storage):
    log = LOGS / "sim_render_jpeg.lcmlog"
    result = convert(log, tmp_path / "bag", storage)
    counts, events = lcm_counts(log)
    rows = read_bag(tmp_path / "bag")
    per_topic = Counter(topic for topic, _t, _m in rows)
    expected = Counter()
    for channel, n in counts.items():
        names = [t for t, spec in mapping.TOPICS.items() if spec.channel == channel]
        for name in TOPICS_PER_MESSAGE.get(channel, names):
            expected["/camera/image_raw/compressed" if name == "image" else name] += n
    expected["/tf_static"] = 1
    for channel in (ch.SIM_CONTROL, ch.LEARNER_STATS):
        expected.pop(channel, None)
    assert per_topic == expected and counts[ch.TRACKS] >= 40 and counts[ch.CAMERA_IMAGE] >= 40
    assert result["not_mapped"] == {ch.LEARNER_STATS: counts[ch.LEARNER_STATS]}
    tracks = [m for c, m in events if c == ch.TRACKS]
    targets = [m for topic, _t, m in rows if topic == "/tracks/target"]
    assert len(targets) == len(tracks)
    seen = 0
    for lcm_msg, ros in zip(tracks, targets):
        assert mapping.utime_of(ros.header) == lcm_msg.utime
        if not lcm_msg.target_lost:
            x1, y1, x2, y2 = lcm_msg.target_box
            b = ros.bbox
            assert (b.center.position.x, b.size_x) == pytest.approx(((x1 + x2) / 2, x2 - x1), rel=1e-6)
            assert ros.id == str(lcm_msg.target_id)
            seen += 1
    assert seen >= 30
    images = [m for topic, _t, m in rows if topic == "/camera/image_raw/compressed"]
    assert images[0].format == "jpeg" and mapping.utime_of(images[0].header) == \
        next(m for c, m in events if c == ch.CAMERA_IMAGE).utime


def test_the_command_line_refuses_an_existing_folder_and_a_missing_log(tmp_path):
    cmd = [sys.executable, "-m", "services.tools.to_rosbag"]
    (tmp_path / "bag").mkdir()
    r = subprocess.run([*cmd, str(LOGS / "sim_oracle.lcmlog"), "-o", str(tmp_path / "bag")], cwd=ROOT,
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "exists" in r.stderr
    r = subprocess.run([*cmd, str(tmp_path / "none.lcmlog")], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    garbage = tmp_path / "garbage.lcmlog"
    garbage.write_bytes(b"\x00" * 1000)
    r = subprocess.run([*cmd, str(garbage), "-o", str(tmp_path / "g")], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr


def test_a_recorded_message_without_a_ros2_form_is_counted_and_dropped(tmp_path):
    """A ROBOT_STATE with the zero quaternion (no rotation) among valid ones: counted by reason, the rest written."""
    import lcm

    import aquatrack

    log = lcm.EventLog(str(tmp_path / "run.lcmlog"), "w", overwrite=True)
    for k, q in enumerate(([0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])):
        s = aquatrack.robot_state_t()
        s.utime, s.orientation_xyzw = 1_000 * (k + 1), q
        log.write_event(s.utime, ch.ROBOT_STATE, s.encode())
    log.close()
    result = convert(tmp_path / "run.lcmlog", tmp_path / "bag")
    assert result["topics"]["/odom"] == 2 and sum(result["dropped"].values()) == 1
    assert Counter(topic for topic, _t, _m in read_bag(tmp_path / "bag"))["/odom"] == 2
