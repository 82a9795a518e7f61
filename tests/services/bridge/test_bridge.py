"""The ROS 2 bridge inside the isolated bus, against a Cyclone DDS peer that uses ROS 2's names as a ROS 2 node
would (rt/<topic>, pkg::msg::dds_::Name_): every message of a replayed log arrives and its bytes are rosbags'
CDR; a ROS 2 camera feeds the detector; no command-like ROS 2 topic becomes an LCM message; and the bridge
cannot send a command a signed bus accepts."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import cv2
import lcm
import numpy as np
import pytest

import aquatrack
from services.bridge.core import INPUT_CHANNELS
from services.ros2 import mapping
from services.ros2.dds import dds_type, from_dds, to_dds, wire_topic
from services.ros2.types import typestore
from services.runtime import channels as ch
from services.runtime.bus import Bus, write_key
from tests.conftest import ROOT
from tests.helpers import start_service, wait_heartbeat
from tests.replay.harness import LOGS

STORE = typestore("jazzy")
CYCLONE = {"CYCLONEDDS_URI": (ROOT / "deploy" / "cyclonedds.xml").as_uri()}
_domains = iter(range(40, 200))


@pytest.fixture
def domain():
    os.environ.update(CYCLONE)
    return next(_domains)


def participant(domain_id):
    from cyclonedds.domain import DomainParticipant

    return DomainParticipant(domain_id)


def reader(dp, topic: str, msgtype: str):
    from cyclonedds.core import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic

    return DataReader(dp, Topic(dp, wire_topic(topic), dds_type(msgtype)),
                      qos=Qos(Policy.Reliability.Reliable(max_blocking_time=100_000_000), Policy.History.KeepAll))


def writer(dp, topic: str, msgtype: str):
    from cyclonedds.core import Policy, Qos
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    return DataWriter(dp, Topic(dp, wire_topic(topic), dds_type(msgtype)),
                      qos=Qos(Policy.Reliability.Reliable(max_blocking_time=100_000_000), Policy.History.KeepAll))


def stop(service):
    service.send_signal(signal.SIGTERM)
    try:
        return service.communicate(timeout=10)[0]
    except subprocess.TimeoutExpired:
        service.kill()
        return service.communicate()[0]


def log_messages(channels):
    out = []
    for event in lcm.EventLog(str(LOGS / "sim_oracle.lcmlog"), "r"):
        if event.channel in channels:
            try:
                out.append((event.channel, ch.CHANNELS[event.channel].msg_type.decode(event.data)))
            except ValueError:
                continue
    return out


def test_every_message_of_a_replayed_log_reaches_a_ros2_subscriber_as_rosbags_cdr(udpm_url, domain):
    service = start_service("services.bridge", udpm_url, "--domain-id", str(domain), env=CYCLONE)
    bus = Bus(udpm_url)
    dp = participant(domain)
    topics = {"/cmd_vel": "geometry_msgs/msg/TwistStamped", "/tracks": "vision_msgs/msg/Detection2DArray",
              "/tracks/target": "vision_msgs/msg/Detection2D", "/odom": "nav_msgs/msg/Odometry",
              "/imu": "sensor_msgs/msg/Imu", "/tf": "tf2_msgs/msg/TFMessage"}
    readers = {t: reader(dp, t, m) for t, m in topics.items()}
    try:
        assert wait_heartbeat(bus, "bridge", 30) is not None
        time.sleep(1.0)  # DDS discovery between the bridge's writers (made on first use) and these readers
        sent, expected = Counter(), {t: [] for t in topics}
        for channel, msg in log_messages((ch.ROBOT_CMD, ch.TRACKS, ch.ROBOT_STATE))[:300]:
            bus.publish(channel, msg)  # fresh sender fields: a live mux's, not the recorded run's
            sent[channel] += 1
            for topic, ros in mapping.to_ros(channel, msg, STORE):
                expected[topic].append(bytes(STORE.serialize_cdr(ros, ros.__msgtype__)))
            time.sleep(0.004)
        got = {t: [] for t in topics}
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and any(len(got[t]) < len(expected[t]) for t in topics):
            for t, r in readers.items():
                got[t] += [s.serialize() for s in r.take(N=100)]
            time.sleep(0.05)
    finally:
        output = stop(service)
    assert min(sent.values()) >= 50, sent
    for t in topics:
        assert len(got[t]) == len(expected[t]), (t, len(got[t]), len(expected[t]), output[-2000:])
        assert got[t] == expected[t], t  # the very bytes rosbags makes (so a bag and the wire agree)
    cmd = STORE.deserialize_cdr(got["/cmd_vel"][0], "geometry_msgs/msg/TwistStamped")
    first = next(m for c, m in log_messages((ch.ROBOT_CMD,)))
    assert cmd.twist.angular.z == pytest.approx(-first.yaw_rate_rad_s, abs=1e-6)


def test_a_ros2_camera_feeds_the_detector_and_a_malformed_frame_is_counted(udpm_url, domain):
    renders = [rgb for _c, rgb in _render_frames()]
    service = start_service("services.bridge", udpm_url, "--domain-id", str(domain), "--ros-in", "true", env=CYCLONE)
    detector = start_service("services.detector", udpm_url, "--backend", "cnn")
    bus = Bus(udpm_url)
    tracks = []
    bus.subscribe(ch.TRACKS, tracks.append)
    dp = participant(domain)
    cam = writer(dp, "/camera/image_raw", "sensor_msgs/msg/Image")
    try:
        assert wait_heartbeat(bus, "bridge", 30) is not None and wait_heartbeat(bus, "detector", 30) is not None
        time.sleep(1.0)
        sent = 0
        for k, rgb in enumerate(renders):
            now = time.time_ns() // 1000
            h, w = rgb.shape[:2]
            data = rgb.ravel()[:-5] if k == 5 else rgb.ravel()  # frame 5 cut short: malformed
            ros = STORE.types["sensor_msgs/msg/Image"](header=mapping.header(STORE, now, "camera_optical"), height=h,
                                                       width=w, encoding="rgb8", is_bigendian=0, step=3 * w, data=data)
            cam.write(to_dds(ros))
            sent += k != 5
            t_end = time.monotonic() + 1.0
            while len(tracks) < sent and time.monotonic() < t_end:
                bus.handle(0.01)
        beat = wait_heartbeat(bus, "bridge", 5, lambda hb: hb.dropped >= 1)
    finally:
        stop(detector)
        output = stop(service)
    assert len(renders) >= 20 and len(tracks) == sent, (len(tracks), sent, output[-2000:])
    assert beat is not None and beat.dropped == 1 and beat.received == sent + len(tracks)  # its frames and TRACKS out
    assert sum(not t.target_lost for t in tracks) > sent // 2  # the diver was detected in the driver's frames


def _render_frames():
    for event in lcm.EventLog(str(LOGS / "sim_render_jpeg.lcmlog"), "r"):
        if event.channel == ch.CAMERA_IMAGE:
            msg = aquatrack.image_t.decode(event.data)
            bgr = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
            yield ch.CAMERA_IMAGE, np.ascontiguousarray(bgr[..., ::-1])


def test_no_command_topic_becomes_an_lcm_message(udpm_url, domain):
    """A ROS 2 publisher on every command-like topic while the bridge runs with its inputs on: nothing reaches
    LCM on a channel the bridge does not own (its inputs stay silent too: nobody published them)."""
    service = start_service("services.bridge", udpm_url, "--domain-id", str(domain), "--ros-in", "true", env=CYCLONE)
    bus = Bus(udpm_url)
    seen = Counter()
    bus.subscribe_raw(".*", lambda channel, _data: seen.update([channel]))
    dp = participant(domain)
    writers = [writer(dp, t, mapping.TOPICS[t].msgtype) for t in mapping.COMMAND_TOPICS]
    try:
        assert wait_heartbeat(bus, "bridge", 30) is not None
        time.sleep(1.0)
        for _ in range(50):
            for w in writers:
                w.write(to_dds(mapping.twist(STORE, time.time_ns() // 1000, "base_link", (0.5, 0, 0), (0, 0.1, -0.3))))
            bus.handle(0.02)
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            bus.handle(0.05)
    finally:
        stop(service)
    assert set(seen) <= {ch.HEARTBEAT, "LCM_SELF_TEST"}, seen  # the bridge's heartbeats, LCM's own self-test
    assert not set(seen) & set(INPUT_CHANNELS)


def test_a_robot_cmd_the_bridge_could_send_is_rejected_by_a_signed_simulator(udpm_url, tmp_path):
    """The bridge holds no key (it refuses one): a ROBOT_CMD from a key-less bus, as the bridge's, is dropped as
    unauthenticated by the simulator's keyed bus, which takes the mux's."""
    key = write_key(tmp_path / "bus.key")
    from services.runtime.bus import read_key

    sim, mux, keyless = Bus(udpm_url, read_key(key)), Bus(udpm_url, read_key(key)), Bus(udpm_url)
    accepted = []
    sim.subscribe(ch.ROBOT_CMD, accepted.append)
    cmd = aquatrack.robot_cmd_t()
    cmd.utime, cmd.speed_m_s = 1, 0.5
    keyless.publish(ch.ROBOT_CMD, cmd)
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:
        sim.handle(0.05)
    assert accepted == [] and sim.counters.foreign == 1
    mux.publish(ch.ROBOT_CMD, cmd)
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end and not accepted:
        sim.handle(0.05)
    assert len(accepted) == 1
    r = subprocess.run([sys.executable, "-m", "services.bridge", "--bus-key-file", str(key)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "holds no bus key" in r.stderr


def test_the_dds_types_serialise_as_rosbags_does():
    """Every message the mapping makes, through the generated Cyclone type and back: the same bytes."""
    img = aquatrack.image_t()
    img.width, img.height, img.data = 4, 2, bytes(range(24))
    img.data_size = 24
    state = aquatrack.robot_state_t()
    state.orientation_xyzw = [0.0, 0.0, 0.0, 1.0]
    hb = aquatrack.heartbeat_t()
    hb.service = "pid"
    for channel, msg in ((ch.CAMERA_IMAGE, img), (ch.ROBOT_STATE, state), (ch.HEARTBEAT, hb),
                         (ch.MUX_STATUS, aquatrack.mux_status_t()), (ch.DEPTH, aquatrack.depth_t())):
        for topic, ros in mapping.to_ros(channel, msg, STORE):
            cdr = bytes(STORE.serialize_cdr(ros, ros.__msgtype__))
            sample = to_dds(ros)
            assert sample.serialize() == cdr, topic
            assert bytes(STORE.serialize_cdr(from_dds(sample, ros.__msgtype__), ros.__msgtype__)) == cdr
    assert type(to_dds(ros)).__idl_typename__ == "sensor_msgs::msg::dds_::FluidPressure_"


def test_the_launcher_starts_the_bridge_keyless_on_a_signed_bus(tmp_path, domain):
    """deploy/start-sim.sh's stack with --ros2-bridge (the bus signed, --bus-auth): the bridge runs without the
    key (its command line, read from /proc while it runs) and a ROS 2 reader sees the run's commands on /cmd_vel."""
    dp = participant(0)
    cmd = reader(dp, "/cmd_vel", "geometry_msgs/msg/TwistStamped")
    run = subprocess.Popen([sys.executable, "-m", "services.launcher", "--target", "sim", "--bus-auth", "--ros2-bridge",
                            "--frames", "400", "--clock", "realtime", "--mode", "pid_only", "--quiet", "--no-record",
                            "--report-dir", str(tmp_path / "run")], cwd=ROOT, env=dict(os.environ, **CYCLONE),
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    taken, bridge_args, mux_args = 0, None, None
    t_end = time.monotonic() + 120
    while run.poll() is None and time.monotonic() < t_end:
        taken += len(cmd.take(N=100))
        for proc in Path("/proc").glob("[0-9]*"):
            try:  # the launcher's own children only (other runs may share this machine)
                if int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1]) != run.pid:
                    continue
                args = (proc / "cmdline").read_bytes().split(b"\0")
            except (OSError, ValueError, IndexError):
                continue
            if b"services.bridge" in args:
                bridge_args = args
            elif b"services.mux" in args:
                mux_args = args
        time.sleep(0.05)
    out = run.communicate(timeout=60)[0]
    assert run.returncode == 0, out[-1500:]
    assert bridge_args is not None and b"--bus-key-file" not in bridge_args
    assert mux_args is not None and b"--bus-key-file" in mux_args  # the run was signed
    assert taken >= 200, (taken, out[-1500:])  # 400 frames at 25 Hz: the reader joined within the first 8 s
