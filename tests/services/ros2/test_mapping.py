"""services/ros2/mapping.py against hand-computed values, both ways: REP-103 signs (ROBOT_CMD's +yaw = turn
right is angular.z < 0), units (depth -> pressure in Pa), stamps from utime, body-frame odometry twist, pixel
boxes of normalised track states; every message it makes survives CDR serialisation with rosbags."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

import aquatrack
from services.ros2 import mapping as m
from services.ros2.types import typestore
from services.runtime import channels as ch

STORE = typestore("jazzy")
UTIME = 1_234_567_890


def roundtrip(ros):
    """The message through CDR and back (what a bag or the DDS wire carries)."""
    return STORE.deserialize_cdr(bytes(STORE.serialize_cdr(ros, ros.__msgtype__)), ros.__msgtype__)


def one(channel, msg, topic):
    pairs = dict(m.to_ros(channel, msg, STORE))
    assert all(m.TOPICS[t].msgtype == r.__msgtype__ and m.TOPICS[t].channel == channel for t, r in pairs.items())
    return roundtrip(pairs[topic])


def test_stamps_come_from_utime_to_the_microsecond():
    t = m.stamp(STORE, UTIME)
    assert (t.sec, t.nanosec) == (1234, 567_890_000) and m.utime_of(t) == UTIME


def test_robot_cmd_follows_rep_103_yaw_right_is_negative_z():
    cmd = aquatrack.robot_cmd_t()
    cmd.utime, cmd.speed_m_s, cmd.heave_m_s = UTIME, 0.5, -0.2
    cmd.roll_rate_rad_s, cmd.pitch_rate_rad_s, cmd.yaw_rate_rad_s = 0.05, 0.1, 0.3
    ros = one(ch.ROBOT_CMD, cmd, "/cmd_vel")
    tw = ros.twist
    assert (tw.linear.x, tw.linear.z) == pytest.approx((0.5, -0.2))
    assert (tw.angular.x, tw.angular.y, tw.angular.z) == pytest.approx((0.05, 0.1, -0.3))  # turn right: z < 0
    assert ros.header.frame_id == "base_link" and m.utime_of(ros.header) == UTIME
    back = m.command_from_ros(ros)
    assert (back.yaw_rate_rad_s, back.pitch_rate_rad_s, back.speed_m_s) == pytest.approx((0.3, 0.1, 0.5))


def test_an_invalid_proposal_has_nan_rates_and_a_valid_one_the_same_signs():
    rate = aquatrack.rate_cmd_t()
    rate.utime, rate.valid, rate.yaw_rate_rad_s, rate.pitch_rate_rad_s = UTIME, True, -0.2, 0.1
    assert one(ch.DQN_RATE, rate, "/proposals/dqn").twist.angular.z == pytest.approx(0.2)
    rate.valid = False
    assert math.isnan(one(ch.PID_RATE, rate, "/proposals/pid").twist.angular.z)


def test_odometry_pose_in_the_world_twist_in_the_body_and_back():
    """Facing +y (yaw 90 deg) and moving along +y in the world: forward (+x) in the body frame."""
    s = aquatrack.robot_state_t()
    s.utime, s.position_m = UTIME, [1.0, 2.0, -3.0]
    s.orientation_xyzw = [0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)]
    s.rpy_rad, s.linear_velocity_m_s, s.angular_velocity_rad_s = [0.0, 0.0, math.pi / 2], [0.0, 1.0, 0.0], [0.0, 0.0, 0.2]
    s.depth_m = 3.0
    odom = one(ch.ROBOT_STATE, s, "/odom")
    v = odom.twist.twist.linear
    assert (v.x, v.y, v.z) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    assert (odom.header.frame_id, odom.child_frame_id) == ("world", "base_link")
    assert odom.pose.pose.position.z == -3.0 and odom.twist.twist.angular.z == 0.2
    back = m.state_from_odometry(odom)
    assert back.linear_velocity_m_s == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)
    assert back.rpy_rad == pytest.approx([0.0, 0.0, math.pi / 2]) and back.depth_m == 3.0
    assert back.source == aquatrack.robot_state_t.SOURCE_DVL
    imu = one(ch.ROBOT_STATE, s, "/imu")
    assert imu.linear_acceleration_covariance[0] == -1.0 and imu.angular_velocity.z == 0.2  # REP-145: not provided
    tf = one(ch.ROBOT_STATE, s, "/tf").transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id, tf.transform.translation.y) == ("world", "base_link", 2.0)
    odom.pose.pose.orientation.w = 3.0
    with pytest.raises(m.MappingError, match="norm"):
        m.state_from_odometry(odom)


def test_depth_is_a_fluid_pressure_in_pascal():
    d = aquatrack.depth_t()
    d.utime, d.valid, d.depth_m = UTIME, True, 2.0
    ros = one(ch.DEPTH, d, "/depth/pressure")
    assert ros.fluid_pressure == pytest.approx(101_325.0 + 1000.0 * 9.80665 * 2.0)  # 120,938.3 Pa
    back = m.depth_from_pressure(ros)
    assert back.valid and back.depth_m == pytest.approx(2.0)
    d.valid = False
    ros = one(ch.DEPTH, d, "/depth/pressure")
    assert math.isnan(ros.fluid_pressure) and not m.depth_from_pressure(ros).valid


def test_detections_are_pixel_boxes_with_class_and_score():
    msg = aquatrack.detection_list_t()
    msg.utime, msg.frame_seq, msg.image_width, msg.image_height = UTIME, 7, 320, 240
    d = aquatrack.detection_t()
    d.x1, d.y1, d.x2, d.y2, d.confidence, d.class_id = 10.0, 20.0, 50.0, 100.0, 0.75, 0
    msg.detections, msg.num_detections = [d], 1
    ros = one(ch.DETECTIONS, msg, "/detections")
    b = ros.detections[0].bbox
    assert (b.center.position.x, b.center.position.y, b.size_x, b.size_y) == (30.0, 60.0, 40.0, 80.0)
    hyp = ros.detections[0].results[0].hypothesis
    assert (hyp.class_id, hyp.score) == ("0", 0.75)
    back = m.detections_from_ros(ros, 7, 320, 240)
    assert (back.detections[0].x1, back.detections[0].y2, back.detections[0].confidence) == (10.0, 100.0, 0.75)
    ros.detections[0].results[0].hypothesis.class_id = "diver"
    with pytest.raises(m.MappingError, match="class index"):
        m.detections_from_ros(ros, 7, 320, 240)


def test_tracks_carry_ids_boxes_and_the_target():
    """x_c 0.5, y_c -0.5, area 1% of 320 x 240 = 768 px^2, ratio 0.5: centre (240, 60), 19.60 x 39.19 px."""
    msg = aquatrack.track_list_t()
    msg.utime, msg.frame_seq, msg.image_width, msg.image_height = UTIME, 9, 320, 240
    t = aquatrack.track_t()
    t.id, t.state = 4, [0.5, -0.5, 0.01, 0.5, 0.9]
    msg.tracks, msg.num_tracks = [t], 1
    msg.target_id, msg.target_lost, msg.target_state = 4, False, list(t.state)
    msg.target_box = [230.0, 40.0, 250.0, 80.0]
    ros = one(ch.TRACKS, msg, "/tracks")
    b, w = ros.detections[0].bbox, math.sqrt(768 * 0.5)
    assert ros.detections[0].id == "4"
    assert (b.center.position.x, b.center.position.y, b.size_x, b.size_y) == pytest.approx((240, 60, w, 768 / w))
    target = one(ch.TRACKS, msg, "/tracks/target")
    assert target.id == "4" and target.bbox.size_x == 20.0 and target.results[0].hypothesis.score == pytest.approx(0.9)
    back = m.tracks_from_ros(ros, target, 9, 320, 240)
    assert back.tracks[0].id == 4 and back.tracks[0].state == pytest.approx(t.state, abs=1e-6)
    assert back.target_box == [230.0, 40.0, 250.0, 80.0] and back.target_id == 4 and not back.target_lost
    msg.target_lost, msg.target_id, msg.target_box = True, -1, [0.0] * 4
    lost = one(ch.TRACKS, msg, "/tracks/target")
    assert lost.id == "" and not lost.results
    assert m.tracks_from_ros(ros, lost, 9, 320, 240).target_lost


def test_images_rgb_bgr_mono_jpeg_and_refusals():
    pixels = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)  # 3 wide, 2 high
    img = aquatrack.image_t()
    img.utime, img.frame_seq, img.width, img.height, img.encoding = UTIME, 3, 3, 2, aquatrack.image_t.ENCODING_RGB8
    img.data, img.data_size = pixels.tobytes(), pixels.size
    ros = one(ch.CAMERA_IMAGE, img, "/camera/image_raw")
    assert (ros.encoding, ros.step, ros.width, ros.height) == ("rgb8", 9, 3, 2)
    assert m.image_from_ros(ros, 3).data == pixels.tobytes()
    ros.encoding, ros.data = "bgr8", pixels[..., ::-1].copy().ravel()
    assert m.image_from_ros(ros, 3).data == pixels.tobytes()
    ros.encoding, ros.step, ros.data = "mono8", 3, pixels[..., 0].copy().ravel()
    assert np.frombuffer(m.image_from_ros(ros, 3).data, np.uint8).reshape(2, 3, 3)[1, 2].tolist() == [15] * 3
    ros.encoding = "16UC1"
    with pytest.raises(m.MappingError, match="encoding"):
        m.image_from_ros(ros, 3)
    ros.encoding, ros.step = "rgb8", 8
    with pytest.raises(m.MappingError, match="step"):
        m.image_from_ros(ros, 3)
    jpeg = cv2.imencode(".jpg", np.full((24, 32, 3), 128, np.uint8))[1].tobytes()
    img.encoding, img.width, img.height, img.data, img.data_size = aquatrack.image_t.ENCODING_JPEG, 32, 24, jpeg, len(jpeg)
    comp = one(ch.CAMERA_IMAGE, img, "/camera/image_raw/compressed")
    back = m.image_from_ros(comp, 3)
    assert comp.format == "jpeg" and back.data == jpeg and (back.width, back.height) == (32, 24)
    resized, changed = m.fit_image(back, 16, 12)
    assert changed and (resized.width, resized.height) == (16, 12)
    assert cv2.imdecode(np.frombuffer(resized.data, np.uint8), cv2.IMREAD_COLOR).shape == (12, 16, 3)
    comp.format, comp.data = "tiff", np.zeros(4, np.uint8)
    with pytest.raises(m.MappingError, match="format"):
        m.image_from_ros(comp, 3)


def test_camera_info_is_the_pinhole_of_the_field_of_view():
    """320 x 240 at a 60 degree vertical field of view: f = 120 / tan(30 deg) = 207.85 px, centre (160, 120)."""
    info = roundtrip(m.camera_info(STORE, UTIME, 320, 240))
    assert info.k[[0, 4, 2, 5]] == pytest.approx([207.846, 207.846, 160.0, 120.0], abs=1e-3)
    assert info.header.frame_id == "camera_optical" and info.distortion_model == "plumb_bob"


def test_mux_status_and_heartbeat_as_diagnostics_both_ways():
    mux = aquatrack.mux_status_t()
    mux.utime, mux.frame_seq, mux.mode, mux.source, mux.reason = UTIME, 5, 2, 1, "dqn fresh"
    mux.safety_flags, mux.outer_margin, mux.dqn_fresh, mux.tracks_fresh = 4, 0.2, True, False
    ros = one(ch.MUX_STATUS, mux, "/mux/status")
    assert ros.status[0].level == 1 and ros.status[0].message == "dqn fresh"  # a safety flag: WARN
    back = m.mux_status_from_ros(ros)
    assert (back.frame_seq, back.safety_flags, back.dqn_fresh, back.tracks_fresh) == (5, 4, True, False)
    assert back.outer_margin == pytest.approx(0.2)
    hb = aquatrack.heartbeat_t()
    hb.utime, hb.service, hb.received, hb.dropped, hb.uptime_s = UTIME, "pid", 100, 0, 4.5
    hb.missed_channel, hb.missed_on_channel, hb.n_missed_channels = ["TRACKS"], [3], 1
    ros = one(ch.HEARTBEAT, hb, "/diagnostics")
    assert ros.status[0].name == "aquatrack/pid" and ros.status[0].level == 0
    back = m.heartbeat_from_ros(ros)
    assert (back.service, back.received, back.uptime_s, back.missed_channel, back.missed_on_channel) == \
        ("pid", 100, 4.5, ["TRACKS"], [3])
    ros.status[0].values = ros.status[0].values[1:]
    with pytest.raises(m.MappingError):
        m.heartbeat_from_ros(ros)


def test_every_mapped_channel_has_its_topics_in_the_table_and_the_rest_none():
    mapped = {t.channel for t in m.TOPICS.values()}
    assert mapped == set(ch.CHANNELS) - {ch.SIM_CONTROL, ch.LEARNER_STATS}
    assert m.to_ros(ch.SIM_CONTROL, aquatrack.sim_control_t(), STORE) == []
    assert set(m.COMMAND_TOPICS) == {"/cmd_vel", "/proposals/pid", "/proposals/pid_speed", "/proposals/dqn",
                                     "/proposals/spiral"}


def test_humble_is_selectable_and_an_unknown_distro_refused():
    assert "vision_msgs/msg/Detection2DArray" in typestore("humble").types
    with pytest.raises(ValueError, match="unknown ROS 2 distro"):
        typestore("rolling")


def test_the_bridges_gate_drops_stale_future_and_repeated_stamps():
    from services.bridge.core import BridgeConfig, InputGate

    gate = InputGate(BridgeConfig(ros_in=True))
    now = 1_000_000_000_000
    d = aquatrack.depth_t()
    d.valid, d.depth_m = True, 1.0

    def pressure(utime):
        d.utime = utime
        return dict(m.to_ros(ch.DEPTH, d, STORE))["/depth/pressure"]

    assert gate.take("/depth/pressure", pressure(now - 2_000_000), now) is None  # 2 s old
    assert gate.take("/depth/pressure", pressure(now + 5_000_000_000), now) is None  # a stamp far in the future
    taken = gate.take("/depth/pressure", pressure(now - 10_000), now)
    assert taken is not None and taken[0] == ch.DEPTH and taken[1].depth_m == pytest.approx(1.0)
    assert gate.take("/depth/pressure", pressure(now - 10_000), now) is None  # not after the last one
    assert sum(gate.dropped.values()) == 3 and len(gate.dropped) == 3
