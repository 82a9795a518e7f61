"""The one mapping between the stack's LCM messages and ROS 2 messages (pure: no LCM bus, no DDS; stamps from
``utime``). ``TOPICS`` is the table of topics; ``to_ros`` gives the ROS 2 messages of one LCM message and the
``*_from_ros`` functions the LCM message of ROS 2 ones (frame_seq and image size from the caller, where the
ROS 2 message has none). Conventions (REP-103, REP-105, REP-145):

- Body frame ``base_link``: x forward, y left, z up, as the LCM types already are; roll and pitch rates agree
  (positive: right side down, nose down); ROBOT_CMD's yaw rate is positive turning right, so ``angular.z =
  -yaw_rate``. World frame ``world`` (z up, z = 0 at the surface, as the simulator's): Odometry's pose in it,
  its twist in ``base_link`` (the body-frame velocity R^T v).
- DEPTH as sensor_msgs/FluidPressure: p = p_atm + rho g depth [Pa] (Ros2Conventions); an invalid reading is a
  NaN pressure, and a NaN or negative depth maps back to an invalid one.
- DETECTIONS, ORACLE_DETECTIONS and TRACKS as vision_msgs/Detection2DArray (pixel boxes: centre and size;
  ``results[0].hypothesis``: class id and score; a track's ``id`` its SORT id); the tracked target as a
  vision_msgs/Detection2D of its own (id "" and no results when lost).
- The commands as geometry_msgs/TwistStamped; an invalid proposal has NaN rates.
- MUX_STATUS and HEARTBEAT as diagnostic_msgs/DiagnosticArray (one status, every field a key/value; WARN where a
  safety flag is set or a service dropped or failed to decode input).
A ROS 2 message that cannot be mapped (an unknown encoding, a malformed field) raises MappingError, which a
shell counts and drops.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

import aquatrack
from services.runtime import channels as ch
from services.runtime.config import param
from sim.params import CameraParams, SwimmerParams


@dataclass(frozen=True)
class Topic:
    name: str
    """ROS 2 topic name."""
    msgtype: str
    """ROS 2 message type (package/msg/Name)."""
    channel: str
    """The LCM channel it comes from or goes to."""


def _topics(*rows) -> dict[str, Topic]:
    return {name: Topic(name, msgtype, channel) for name, msgtype, channel in rows}


TOPICS = _topics(
    ("/camera/image_raw", "sensor_msgs/msg/Image", ch.CAMERA_IMAGE),
    ("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", ch.CAMERA_IMAGE),
    ("/camera/camera_info", "sensor_msgs/msg/CameraInfo", ch.CAMERA_IMAGE),
    ("/odom", "nav_msgs/msg/Odometry", ch.ROBOT_STATE),
    ("/imu", "sensor_msgs/msg/Imu", ch.ROBOT_STATE),
    ("/tf", "tf2_msgs/msg/TFMessage", ch.ROBOT_STATE),
    ("/depth/pressure", "sensor_msgs/msg/FluidPressure", ch.DEPTH),
    ("/detections", "vision_msgs/msg/Detection2DArray", ch.DETECTIONS),
    ("/oracle/detections", "vision_msgs/msg/Detection2DArray", ch.ORACLE_DETECTIONS),
    ("/tracks", "vision_msgs/msg/Detection2DArray", ch.TRACKS),
    ("/tracks/target", "vision_msgs/msg/Detection2D", ch.TRACKS),
    ("/cmd_vel", "geometry_msgs/msg/TwistStamped", ch.ROBOT_CMD),
    ("/proposals/pid", "geometry_msgs/msg/TwistStamped", ch.PID_RATE),
    ("/proposals/pid_speed", "geometry_msgs/msg/TwistStamped", ch.PID_SPEED),
    ("/proposals/dqn", "geometry_msgs/msg/TwistStamped", ch.DQN_RATE),
    ("/proposals/spiral", "geometry_msgs/msg/TwistStamped", ch.SPIRAL_RATE),
    ("/mux/status", "diagnostic_msgs/msg/DiagnosticArray", ch.MUX_STATUS),
    ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", ch.HEARTBEAT),
    ("/clock", "rosgraph_msgs/msg/Clock", ch.SIM_TICK),
)
"""Every ROS 2 topic of the stack: name -> (type, LCM channel). SIM_CONTROL and LEARNER_STATS have none
(the launcher's control of the simulator; the learner's own statistics, in TensorBoard)."""
COMMAND_TOPICS = tuple(name for name, t in TOPICS.items() if t.msgtype == "geometry_msgs/msg/TwistStamped")
"""The command-like topics: the bridge never turns one into an LCM message."""
IMAGE_TOPIC = {aquatrack.image_t.ENCODING_RGB8: "/camera/image_raw",
               aquatrack.image_t.ENCODING_JPEG: "/camera/image_raw/compressed"}
CAMERA_MOUNT_M = (CameraParams().mount_x_m, 0.0, 0.0)
"""Camera position in the robot frame (x forward, y left, z up) [m]: the simulated robot's mount."""
CAMERA_ROTATION_XYZW = (-0.5, 0.5, -0.5, 0.5)
"""Robot from camera optical frame: the optical z (the viewing direction) is the robot's x (forward), the
optical x (image right) the robot's -y, the optical y (image down) the robot's -z."""
RGB_ENCODINGS = ("rgb8", "bgr8", "mono8")
"""sensor_msgs/Image encodings read into CAMERA_IMAGE (converted to rgb8); others are refused."""


class MappingError(ValueError):
    """A ROS 2 message the stack cannot take; the message says why (counted and dropped by a shell)."""


@dataclass(frozen=True)
class Ros2Conventions:
    world_frame: str = param("world", "frame of poses: the simulator's world, z up, z = 0 at the surface")
    body_frame: str = param("base_link", "the robot's body frame (REP-103: x forward, y left, z up)")
    camera_frame: str = param("camera_optical", "the camera's optical frame (x right, y down, z forward)")
    water_density_kg_m3: float = param(SwimmerParams().rho_kg_m3, "water density of the depth -> pressure "
                                       "conversion [kg/m^3] (the simulator's, sim/params.py)")
    gravity_m_s2: float = param(9.80665, "standard gravity [m/s^2]")
    surface_pressure_pa: float = param(101_325.0, "pressure at the surface: one standard atmosphere [Pa]")
    camera: CameraParams = param(CameraParams(), "the camera model of CameraInfo and of image size checks")


CONVENTIONS = Ros2Conventions()


# -- stamps and small pieces ------------------------------------------------------------------------------
def stamp(store, utime: int):
    return store.types["builtin_interfaces/msg/Time"](sec=int(utime) // 1_000_000, nanosec=int(utime) % 1_000_000 * 1000)


def utime_of(header_or_time) -> int:
    t = getattr(header_or_time, "stamp", header_or_time)
    return int(t.sec) * 1_000_000 + int(t.nanosec) // 1000


def header(store, utime: int, frame: str):
    return store.types["std_msgs/msg/Header"](stamp=stamp(store, utime), frame_id=frame)


def _vec(store, x, y, z):
    return store.types["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def _quat(store, xyzw):
    x, y, z, w = (float(v) for v in xyzw)
    return store.types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def _finite(*values) -> None:
    if not all(math.isfinite(v) for v in values):
        raise MappingError("a non-finite value")


# -- boxes ------------------------------------------------------------------------------------------------
def box_of_state(state, width: int, height: int) -> tuple[float, float, float, float]:
    """(centre x, centre y, width, height) [px] of a track state (x_c, y_c normalised by half the image size,
    area as a fraction of the image, width / height): the inverse of the detector's normalisation."""
    x_c, y_c, area, ratio = (float(v) for v in state[:4])
    area_px = max(area, 0.0) * width * height
    w = math.sqrt(area_px * ratio) if ratio > 0 else 0.0
    h = area_px / w if w > 0 else 0.0
    return width / 2 * (1 + x_c), height / 2 * (1 + y_c), w, h


def state_of_box(cx: float, cy: float, w: float, h: float, score: float, width: int, height: int) -> list[float]:
    """The track state of a pixel box (box_of_state's inverse) with its confidence."""
    if w <= 0 or h <= 0:
        raise MappingError(f"a box of size {w} x {h} px")
    return [(cx - width / 2) / (width / 2), (cy - height / 2) / (height / 2), w * h / (width * height), w / h, score]


def _detection(store, utime: int, frame: str, cx, cy, w, h, scored: list[tuple[str, float]], ident: str):
    t = store.types
    results = [t["vision_msgs/msg/ObjectHypothesisWithPose"](
        hypothesis=t["vision_msgs/msg/ObjectHypothesis"](class_id=cls, score=float(score)),
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0), orientation=_quat(store, (0, 0, 0, 1))),
            covariance=np.zeros(36))) for cls, score in scored]
    bbox = t["vision_msgs/msg/BoundingBox2D"](center=t["vision_msgs/msg/Pose2D"](
        position=t["vision_msgs/msg/Point2D"](x=float(cx), y=float(cy)), theta=0.0), size_x=float(w), size_y=float(h))
    return t["vision_msgs/msg/Detection2D"](header=header(store, utime, frame), results=results, bbox=bbox, id=ident)


def _box(d) -> tuple[float, float, float, float]:
    b = d.bbox
    values = (b.center.position.x, b.center.position.y, b.size_x, b.size_y)
    _finite(*values)
    return values


def _score(d) -> tuple[int, float]:
    if not d.results:
        raise MappingError("a detection without a hypothesis")
    hyp = d.results[0].hypothesis
    try:
        class_id = int(hyp.class_id)
    except ValueError:
        raise MappingError(f"class id {hyp.class_id!r} is not a class index") from None
    _finite(hyp.score)
    return class_id, float(hyp.score)


# -- LCM -> ROS 2 ------------------------------------------------------------------------------------------
def to_ros(channel: str, msg, store, conv: Ros2Conventions = CONVENTIONS) -> list[tuple[str, object]]:
    """The (topic, ROS 2 message) pairs of one LCM message on ``channel`` ([] for a channel without topics)."""
    fn = _TO_ROS.get(channel)
    return fn(msg, store, conv) if fn else []


def _image(msg, store, conv):
    t = store.types
    if msg.encoding not in IMAGE_TOPIC:
        raise MappingError(f"image encoding {msg.encoding} (known: {sorted(IMAGE_TOPIC)})")
    h = header(store, msg.utime, conv.camera_frame)
    data = np.frombuffer(bytes(msg.data), np.uint8).copy()
    if msg.encoding == aquatrack.image_t.ENCODING_JPEG:
        image = t["sensor_msgs/msg/CompressedImage"](header=h, format="jpeg", data=data)
    else:
        image = t["sensor_msgs/msg/Image"](header=h, height=msg.height, width=msg.width, encoding="rgb8",
                                           is_bigendian=0, step=msg.width * 3, data=data)
    return [(IMAGE_TOPIC[msg.encoding], image), ("/camera/camera_info", camera_info(store, msg.utime, msg.width,
                                                                                     msg.height, conv))]


def camera_info(store, utime: int, width: int, height: int, conv: Ros2Conventions = CONVENTIONS):
    """The pinhole model of an image of this size (the camera model's field of view, square pixels, no
    distortion)."""
    cam = CameraParams(width_px=width, height_px=height, vfov_deg=conv.camera.vfov_deg)
    fx, fy, cx, cy = cam.fx_px, cam.fy_px, width / 2, height / 2
    return store.types["sensor_msgs/msg/CameraInfo"](
        header=header(store, utime, conv.camera_frame), height=height, width=width, distortion_model="plumb_bob",
        d=np.zeros(5), k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]), r=np.eye(3).ravel(),
        p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1.0, 0]), binning_x=0, binning_y=0,
        roi=store.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def _unit_quaternion(xyzw) -> Rotation:
    norm = math.sqrt(sum(float(v) ** 2 for v in xyzw))
    if not 0.99 < norm < 1.01:
        raise MappingError(f"an orientation quaternion of norm {norm:.3g}")
    return Rotation.from_quat(xyzw)


def _state(msg, store, conv):
    t = store.types
    rot = _unit_quaternion(msg.orientation_xyzw)
    v_body = rot.inv().apply(msg.linear_velocity_m_s)
    point = t["geometry_msgs/msg/Point"](**dict(zip("xyz", (float(v) for v in msg.position_m))))
    pose = t["geometry_msgs/msg/Pose"](position=point, orientation=_quat(store, msg.orientation_xyzw))
    twist = t["geometry_msgs/msg/Twist"](linear=_vec(store, *v_body), angular=_vec(store, *msg.angular_velocity_rad_s))
    odom = t["nav_msgs/msg/Odometry"](
        header=header(store, msg.utime, conv.world_frame), child_frame_id=conv.body_frame,
        pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))
    no_acceleration = np.zeros(9)
    no_acceleration[0] = -1.0  # REP-145 / sensor_msgs/Imu: -1 in element 0, the field is not provided
    imu = t["sensor_msgs/msg/Imu"](header=header(store, msg.utime, conv.body_frame),
                                   orientation=_quat(store, msg.orientation_xyzw), orientation_covariance=np.zeros(9),
                                   angular_velocity=_vec(store, *msg.angular_velocity_rad_s),
                                   angular_velocity_covariance=np.zeros(9), linear_acceleration=_vec(store, 0, 0, 0),
                                   linear_acceleration_covariance=no_acceleration)
    tf = t["tf2_msgs/msg/TFMessage"](transforms=[transform(store, msg.utime, conv.world_frame, conv.body_frame,
                                                           msg.position_m, msg.orientation_xyzw)])
    return [("/odom", odom), ("/imu", imu), ("/tf", tf)]


def transform(store, utime: int, parent: str, child: str, xyz, xyzw):
    t = store.types
    return t["geometry_msgs/msg/TransformStamped"](
        header=header(store, utime, parent), child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](translation=_vec(store, *xyz), rotation=_quat(store, xyzw)))


def pressure_of_depth(depth_m: float, conv: Ros2Conventions = CONVENTIONS) -> float:
    return conv.surface_pressure_pa + conv.water_density_kg_m3 * conv.gravity_m_s2 * depth_m


def _depth(msg, store, conv):
    p = pressure_of_depth(msg.depth_m, conv) if msg.valid else math.nan
    return [("/depth/pressure", store.types["sensor_msgs/msg/FluidPressure"](
        header=header(store, msg.utime, conv.body_frame), fluid_pressure=p, variance=0.0))]


def _detections(topic):
    def fn(msg, store, conv):
        dets = [_detection(store, msg.utime, conv.camera_frame, (d.x1 + d.x2) / 2, (d.y1 + d.y2) / 2, d.x2 - d.x1,
                           d.y2 - d.y1, [(str(d.class_id), d.confidence)], "") for d in msg.detections]
        return [(topic, store.types["vision_msgs/msg/Detection2DArray"](
            header=header(store, msg.utime, conv.camera_frame), detections=dets))]
    return fn


def _tracks(msg, store, conv):
    w, h = msg.image_width, msg.image_height
    dets = [_detection(store, msg.utime, conv.camera_frame, *box_of_state(t.state, w, h), [("0", t.state[4])], str(t.id))
            for t in msg.tracks]
    x1, y1, x2, y2 = msg.target_box
    target = _detection(store, msg.utime, conv.camera_frame, (x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1,
                        [] if msg.target_lost else [("0", msg.target_state[4])],
                        "" if msg.target_lost else str(msg.target_id))
    return [("/tracks", store.types["vision_msgs/msg/Detection2DArray"](
        header=header(store, msg.utime, conv.camera_frame), detections=dets)), ("/tracks/target", target)]


def twist(store, utime: int, frame: str, linear=(0.0, 0.0, 0.0), angular=(0.0, 0.0, 0.0)):
    t = store.types
    return t["geometry_msgs/msg/TwistStamped"](header=header(store, utime, frame), twist=t["geometry_msgs/msg/Twist"](
        linear=_vec(store, *linear), angular=_vec(store, *angular)))


def _command(msg, store, conv):
    return [("/cmd_vel", twist(store, msg.utime, conv.body_frame, (msg.speed_m_s, 0.0, msg.heave_m_s),
                               (msg.roll_rate_rad_s, msg.pitch_rate_rad_s, -msg.yaw_rate_rad_s)))]


def _proposal(topic):
    def fn(msg, store, conv):
        pitch, yaw = (msg.pitch_rate_rad_s, msg.yaw_rate_rad_s) if msg.valid else (math.nan, math.nan)
        return [(topic, twist(store, msg.utime, conv.body_frame, angular=(0.0, pitch, -yaw)))]
    return fn


def _speed(msg, store, conv):
    return [("/proposals/pid_speed", twist(store, msg.utime, conv.body_frame,
                                           (msg.speed_m_s if msg.valid else math.nan, 0.0, 0.0)))]


MUX_FIELDS = ("frame_seq", "mode", "source", "safety_flags", "outer_margin", "dqn_fresh", "pid_fresh", "spiral_fresh",
              "tracks_fresh")
HEARTBEAT_FIELDS = ("pid", "received", "published", "decode_errors", "dropped", "foreign", "missed", "restarts",
                    "uptime_s")


def _diagnostics(store, utime: int, conv, level: int, name: str, message: str, values: dict):
    t = store.types
    status = t["diagnostic_msgs/msg/DiagnosticStatus"](
        level=level, name=name, message=message, hardware_id="",
        values=[t["diagnostic_msgs/msg/KeyValue"](key=k, value=str(v)) for k, v in values.items()])
    return t["diagnostic_msgs/msg/DiagnosticArray"](header=header(store, utime, conv.body_frame), status=[status])


def _mux(msg, store, conv):
    level = 1 if msg.safety_flags else 0
    return [("/mux/status", _diagnostics(store, msg.utime, conv, level, "aquatrack/mux", msg.reason,
                                         {k: getattr(msg, k) for k in MUX_FIELDS}))]


def _heartbeat(msg, store, conv):
    values = {k: getattr(msg, k) for k in HEARTBEAT_FIELDS}
    values.update({f"missed:{c}": n for c, n in zip(msg.missed_channel, msg.missed_on_channel)})
    level = 1 if msg.dropped or msg.decode_errors else 0
    return [("/diagnostics", _diagnostics(store, msg.utime, conv, level, f"aquatrack/{msg.service}", "", values))]


def _clock(msg, store, conv):
    return [("/clock", store.types["rosgraph_msgs/msg/Clock"](clock=stamp(store, msg.utime)))]


_TO_ROS = {ch.CAMERA_IMAGE: _image, ch.ROBOT_STATE: _state, ch.DEPTH: _depth,
           ch.DETECTIONS: _detections("/detections"), ch.ORACLE_DETECTIONS: _detections("/oracle/detections"),
           ch.TRACKS: _tracks, ch.ROBOT_CMD: _command, ch.PID_RATE: _proposal("/proposals/pid"),
           ch.DQN_RATE: _proposal("/proposals/dqn"), ch.SPIRAL_RATE: _proposal("/proposals/spiral"),
           ch.PID_SPEED: _speed, ch.MUX_STATUS: _mux, ch.HEARTBEAT: _heartbeat, ch.SIM_TICK: _clock}


# -- ROS 2 -> LCM ------------------------------------------------------------------------------------------
def image_from_ros(ros, frame_seq: int):
    """CAMERA_IMAGE of a sensor_msgs/Image (rgb8, bgr8 or mono8, stored as rgb8) or CompressedImage (JPEG kept
    as it is, PNG decoded to rgb8)."""
    msg = aquatrack.image_t()
    msg.utime, msg.frame_seq = utime_of(ros.header), frame_seq
    data = np.asarray(ros.data, np.uint8)
    if hasattr(ros, "format"):
        fmt = ros.format.lower()
        decoded = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if decoded is None or not any(k in fmt for k in ("jpeg", "jpg", "png")):
            raise MappingError(f"a compressed image of format {ros.format!r} that does not decode as JPEG or PNG")
        msg.height, msg.width = decoded.shape[:2]
        if "png" in fmt:
            msg.encoding, pixels = aquatrack.image_t.ENCODING_RGB8, cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB).tobytes()
        else:
            msg.encoding, pixels = aquatrack.image_t.ENCODING_JPEG, data.tobytes()
    else:
        if ros.encoding not in RGB_ENCODINGS:
            raise MappingError(f"image encoding {ros.encoding!r} (known: {', '.join(RGB_ENCODINGS)})")
        channels = 1 if ros.encoding == "mono8" else 3
        if ros.step < ros.width * channels or data.size != ros.step * ros.height or ros.width <= 0 or ros.height <= 0:
            raise MappingError(f"a {ros.width} x {ros.height} {ros.encoding} image with step {ros.step} and "
                               f"{data.size} bytes")
        rows = data.reshape(ros.height, ros.step)[:, :ros.width * channels].reshape(ros.height, ros.width, channels)
        rgb = {"rgb8": rows, "bgr8": rows[..., ::-1], "mono8": np.repeat(rows, 3, axis=2)}[ros.encoding]
        msg.width, msg.height, msg.encoding = ros.width, ros.height, aquatrack.image_t.ENCODING_RGB8
        pixels = np.ascontiguousarray(rgb).tobytes()
    msg.data, msg.data_size = pixels, len(pixels)
    return msg


def fit_image(msg, width: int, height: int):
    """``msg`` at the camera's size: (msg, False) when it already is, else (a resized copy, True)."""
    if (msg.width, msg.height) == (width, height):
        return msg, False
    out = aquatrack.image_t()
    out.utime, out.frame_seq, out.width, out.height, out.encoding = msg.utime, msg.frame_seq, width, height, msg.encoding
    if msg.encoding == aquatrack.image_t.ENCODING_JPEG:
        pixels = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        ok, jpeg = cv2.imencode(".jpg", cv2.resize(pixels, (width, height), interpolation=cv2.INTER_AREA))
        data = jpeg.tobytes()
    else:
        pixels = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width, 3)
        data = cv2.resize(pixels, (width, height), interpolation=cv2.INTER_AREA).tobytes()
    out.data, out.data_size = data, len(data)
    return out, True


def state_from_odometry(ros):
    """ROBOT_STATE (source DVL: an estimate) of a nav_msgs/Odometry in the conventions above."""
    p, q = ros.pose.pose.position, ros.pose.pose.orientation
    v, w = ros.twist.twist.linear, ros.twist.twist.angular
    values = (p.x, p.y, p.z, q.x, q.y, q.z, q.w, v.x, v.y, v.z, w.x, w.y, w.z)
    _finite(*values)
    rot = _unit_quaternion([q.x, q.y, q.z, q.w])
    norm = math.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2)
    msg = aquatrack.robot_state_t()
    msg.utime, msg.source = utime_of(ros.header), aquatrack.robot_state_t.SOURCE_DVL
    msg.position_m, msg.orientation_xyzw = [p.x, p.y, p.z], [v / norm for v in (q.x, q.y, q.z, q.w)]
    msg.rpy_rad = rot.as_euler("xyz").tolist()
    msg.linear_velocity_m_s = rot.apply([v.x, v.y, v.z]).tolist()
    msg.angular_velocity_rad_s = [w.x, w.y, w.z]
    msg.depth_m = -p.z
    return msg


def depth_from_pressure(ros, conv: Ros2Conventions = CONVENTIONS):
    msg = aquatrack.depth_t()
    msg.utime = utime_of(ros.header)
    depth = (ros.fluid_pressure - conv.surface_pressure_pa) / (conv.water_density_kg_m3 * conv.gravity_m_s2)
    msg.valid = bool(math.isfinite(depth) and depth >= 0.0)
    msg.depth_m = depth if msg.valid else 0.0
    return msg


def detections_from_ros(ros, frame_seq: int, width: int, height: int, source: int = aquatrack.detection_list_t.SOURCE_CNN):
    msg = aquatrack.detection_list_t()
    msg.utime, msg.frame_seq, msg.image_width, msg.image_height, msg.source = (utime_of(ros.header), frame_seq, width,
                                                                               height, source)
    for d in ros.detections:
        cx, cy, w, h = _box(d)
        det = aquatrack.detection_t()
        det.x1, det.y1, det.x2, det.y2 = cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2
        det.class_id, det.confidence = _score(d)
        msg.detections.append(det)
    msg.num_detections = len(msg.detections)
    return msg


def tracks_from_ros(tracks, target, frame_seq: int, width: int, height: int, frames_lost: int = 0):
    """TRACKS of /tracks and /tracks/target at one frame (rates and counters are not carried: zero)."""
    msg = aquatrack.track_list_t()
    msg.utime, msg.frame_seq, msg.image_width, msg.image_height = utime_of(tracks.header), frame_seq, width, height
    for d in tracks.detections:
        t = aquatrack.track_t()
        try:
            t.id = int(d.id)
        except ValueError:
            raise MappingError(f"track id {d.id!r} is not an integer") from None
        t.state = state_of_box(*_box(d), _score(d)[1], width, height)
        msg.tracks.append(t)
    msg.num_tracks = len(msg.tracks)
    msg.target_lost = not target.id
    if msg.target_lost:
        msg.target_id, msg.target_state, msg.target_box = -1, [0.0] * 5, [0.0] * 4
    else:
        cx, cy, w, h = _box(target)
        try:
            msg.target_id = int(target.id)
        except ValueError:
            raise MappingError(f"target id {target.id!r} is not an integer") from None
        msg.target_state = state_of_box(cx, cy, w, h, _score(target)[1], width, height)
        msg.target_box = [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]
    msg.frames_lost = frames_lost
    return msg


def command_from_ros(ros, frame_seq: int = -1):
    """ROBOT_CMD of a TwistStamped (read from bags and tests; never published on the bus by the bridge)."""
    lin, ang = ros.twist.linear, ros.twist.angular
    msg = aquatrack.robot_cmd_t()
    msg.utime, msg.frame_seq = utime_of(ros.header), frame_seq
    msg.speed_m_s, msg.heave_m_s = lin.x, lin.z
    msg.roll_rate_rad_s, msg.pitch_rate_rad_s, msg.yaw_rate_rad_s = ang.x, ang.y, -ang.z
    return msg


def _values(ros) -> dict[str, str]:
    if len(ros.status) != 1:
        raise MappingError(f"a diagnostic array of {len(ros.status)} statuses (one expected)")
    return {kv.key: kv.value for kv in ros.status[0].values}


def mux_status_from_ros(ros):
    values, msg = _values(ros), aquatrack.mux_status_t()
    msg.utime, msg.reason = utime_of(ros.header), ros.status[0].message
    try:
        for k in MUX_FIELDS:
            kind = type(getattr(msg, k))
            setattr(msg, k, values[k] == "True" if kind is bool else kind(values[k]))
    except (KeyError, ValueError) as exc:
        raise MappingError(f"a mux status without a readable {exc}") from None
    return msg


def heartbeat_from_ros(ros):
    values, msg = _values(ros), aquatrack.heartbeat_t()
    msg.utime, msg.service = utime_of(ros.header), ros.status[0].name.removeprefix("aquatrack/")
    try:
        for k in HEARTBEAT_FIELDS:
            setattr(msg, k, type(getattr(msg, k))(values[k]))
    except (KeyError, ValueError) as exc:
        raise MappingError(f"a heartbeat without a readable {exc}") from None
    try:
        missed = {k.removeprefix("missed:"): int(v) for k, v in values.items() if k.startswith("missed:")}
    except ValueError as exc:
        raise MappingError(f"a heartbeat with an unreadable missed count ({exc})") from None
    msg.missed_channel, msg.missed_on_channel = list(missed), list(missed.values())
    msg.n_missed_channels = len(missed)
    return msg
