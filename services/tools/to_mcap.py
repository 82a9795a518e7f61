"""Convert an lcm-log to MCAP, for Foxglove, PlotJuggler, rerun and every other MCAP reader.

    .venv/bin/python -m services.tools.to_mcap runs/RUN/run.lcmlog -o runs/RUN/run.mcap

Every LCM channel becomes a topic of the same name carrying its messages as JSON, with a JSON Schema
generated from the lcm-gen class of its type (field names, types and array dimensions; one schema per
type, nested types as $defs), so plots and raw views work for everything. Beside them, Foxglove's
well-known schemas (protobuf, from foxglove-schemas-protobuf) so that the data is *seen*:
``/camera/image`` (CompressedImage for JPEG frames, RawImage for rgb8) from CAMERA_IMAGE,
``/camera/detections`` and ``/camera/target`` (ImageAnnotations: the detector's boxes with their
scores; the tracked target's box and id) from DETECTIONS and TRACKS, ``/robot/pose`` (PoseInFrame) and
``/tf`` (FrameTransform world -> robot) from ROBOT_STATE. The images' frame is ``camera``, an optical
frame (x right, y down, z along the optical axis, as Foxglove's camera models expect) at the camera mount
of the simulated robot (sim.params.CameraParams.mount_x_m ahead of the centre of mass, looking forward):
with every image ``/tf`` also gets that robot -> camera transform, so the image's frame_id is in the same
transform tree as the pose. Log and publish times are the lcm-log's event times. A packet of no
aquatrack type (LCM's own LCM_SELF_TEST, a foreign or corrupt packet) is counted per channel and skipped
(the summary line names the channels and their counts); the count of every other channel equals the log's.
"""
from __future__ import annotations

import base64
import json
import sys
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

import aquatrack
from services.ros2.mapping import CAMERA_MOUNT_M, CAMERA_ROTATION_XYZW
from services.runtime.cli import OneLineParser, missing_file, run_tool
from services.tools.lcmlog import DecodedLog, damaged, skipped_text, unreadable

LCM_TO_JSON = {"int8_t": "integer", "int16_t": "integer", "int32_t": "integer", "int64_t": "integer",
               "byte": "integer", "float": "number", "double": "number", "boolean": "boolean", "string": "string"}
WORLD_FRAME, ROBOT_FRAME, CAMERA_FRAME = "world", "robot", "camera"
TARGET_RGBA = (0.1, 0.9, 0.2, 1.0)
DETECTION_RGBA = (1.0, 0.6, 0.0, 1.0)


def lcm_type(name: str) -> type:
    return getattr(aquatrack, name.split(".")[-1])


def json_schema(msg_type: type) -> dict:
    """JSON Schema (draft 2020-12) of an lcm-gen class, from its __slots__, __typenames__ and
    __dimensions__; nested aquatrack types under $defs."""
    defs: dict[str, dict] = {}

    def object_schema(cls: type) -> dict:
        props = {}
        for field, typename, dims in zip(cls.__slots__, cls.__typenames__, cls.__dimensions__):
            if typename == "byte" and dims:  # a byte array: one base64 string, as MCAP JSON tools expect
                props[field] = {"type": "string", "contentEncoding": "base64"}
                continue
            if typename in LCM_TO_JSON:
                item = {"type": LCM_TO_JSON[typename]}
            else:
                nested = lcm_type(typename)
                if nested.__name__ not in defs:
                    defs[nested.__name__] = {}  # placeholder against recursion
                    defs[nested.__name__] = object_schema(nested)
                item = {"$ref": f"#/$defs/{nested.__name__}"}
            for dim in reversed(dims or []):
                item = {"type": "array", "items": item, **({"minItems": dim, "maxItems": dim} if isinstance(dim, int) else {})}
            props[field] = item
        return {"type": "object", "properties": props, "required": list(cls.__slots__), "additionalProperties": False}

    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": f"aquatrack.{msg_type.__name__}",
              **object_schema(msg_type)}
    if defs:
        schema["$defs"] = defs
    return schema


def plain(value):
    """An lcm-gen message as JSON-ready values: byte arrays as base64 strings, as the schema says."""
    if hasattr(value, "__slots__"):
        return {name: plain(getattr(value, name)) for name in value.__slots__}
    if isinstance(value, (bytes, bytearray)):
        return base64.b64encode(value).decode("ascii")
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


class McapExporter:
    """Writes JSON topics (one schema per LCM type) and Foxglove protobuf topics into one MCAP file."""

    def __init__(self, out):
        self.writer = Writer(out, compression=CompressionType.ZSTD)
        self.writer.start(profile="", library="aquatrack to_mcap")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}

    def _channel(self, topic: str, schema_name: str, encoding: str, schema_data, message_encoding: str) -> int:
        if topic not in self._channels:
            if schema_name not in self._schemas:
                self._schemas[schema_name] = self.writer.register_schema(schema_name, encoding, schema_data())
            self._channels[topic] = self.writer.register_channel(topic, message_encoding, self._schemas[schema_name])
        return self._channels[topic]

    def _add(self, channel_id: int, topic: str, data: bytes, t_ns: int) -> None:
        seq = self._sequence.get(topic, 0)
        self._sequence[topic] = seq + 1
        self.writer.add_message(channel_id, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq)

    def write_lcm(self, topic: str, msg, t_ns: int) -> None:
        cls = type(msg)
        cid = self._channel(topic, f"aquatrack.{cls.__name__}", "jsonschema",
                            lambda: json.dumps(json_schema(cls)).encode(), "json")
        self._add(cid, topic, json.dumps(plain(msg)).encode(), t_ns)

    def write_proto(self, topic: str, msg, t_ns: int) -> None:
        from mcap_protobuf.schema import build_file_descriptor_set

        name = type(msg).DESCRIPTOR.full_name
        cid = self._channel(topic, name, "protobuf",
                            lambda: build_file_descriptor_set(type(msg)).SerializeToString(), "protobuf")
        self._add(cid, topic, msg.SerializeToString(), t_ns)

    def finish(self) -> None:
        self.writer.finish()


def stamp(proto_timestamp, utime: int) -> None:
    proto_timestamp.seconds, proto_timestamp.nanos = divmod(int(utime) * 1000, 1_000_000_000)


def foxglove_views(channel: str, msg) -> list[tuple[str, object]]:
    """The Foxglove well-known messages shown for one LCM message (none for most channels)."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    views = []
    if isinstance(msg, aquatrack.image_t):
        if msg.encoding == aquatrack.image_t.ENCODING_JPEG:
            img = CompressedImage(frame_id=CAMERA_FRAME, format="jpeg", data=bytes(msg.data))
        else:
            img = RawImage(frame_id=CAMERA_FRAME, width=msg.width, height=msg.height, encoding="rgb8",
                           step=3 * msg.width, data=bytes(msg.data))
        stamp(img.timestamp, msg.utime)
        mount = FrameTransform(parent_frame_id=ROBOT_FRAME, child_frame_id=CAMERA_FRAME)
        stamp(mount.timestamp, msg.utime)
        mount.translation.x, mount.translation.y, mount.translation.z = CAMERA_MOUNT_M
        mount.rotation.x, mount.rotation.y, mount.rotation.z, mount.rotation.w = CAMERA_ROTATION_XYZW
        views += [("/camera/image", img), ("/tf", mount)]
    elif channel in ("DETECTIONS", "TRACKS"):
        ann = ImageAnnotations()
        if isinstance(msg, aquatrack.detection_list_t):
            boxes = [((d.x1, d.y1, d.x2, d.y2), f"{d.confidence:.2f}", DETECTION_RGBA) for d in msg.detections]
            topic = "/camera/detections"
        else:
            boxes = [] if msg.target_lost else [(tuple(msg.target_box), f"target {msg.target_id}", TARGET_RGBA)]
            topic = "/camera/target"
        for (x1, y1, x2, y2), label, rgba in boxes:
            box = ann.points.add(type=PointsAnnotation.LINE_LOOP, thickness=2)
            stamp(box.timestamp, msg.utime)
            for x, y in ((x1, y1), (x2, y1), (x2, y2), (x1, y2)):
                box.points.add(x=x, y=y)
            box.outline_color.r, box.outline_color.g, box.outline_color.b, box.outline_color.a = rgba
            text = ann.texts.add(text=label, font_size=12)
            stamp(text.timestamp, msg.utime)
            text.position.x, text.position.y = x1, max(0.0, y1 - 4)
            text.text_color.r, text.text_color.g, text.text_color.b, text.text_color.a = rgba
        views.append((topic, ann))
    elif isinstance(msg, aquatrack.robot_state_t):
        (px, py, pz), (qx, qy, qz, qw) = msg.position_m, msg.orientation_xyzw
        pose = PoseInFrame(frame_id=WORLD_FRAME)
        stamp(pose.timestamp, msg.utime)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = px, py, pz
        pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.z, pose.pose.orientation.w = qx, qy, qz, qw
        tf = FrameTransform(parent_frame_id=WORLD_FRAME, child_frame_id=ROBOT_FRAME)
        stamp(tf.timestamp, msg.utime)
        tf.translation.x, tf.translation.y, tf.translation.z = px, py, pz
        tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = qx, qy, qz, qw
        views += [("/robot/pose", pose), ("/tf", tf)]
    return views


def convert(log_path: Path, out_path: Path) -> dict:
    """Writes out_path; returns services.tools.lcmlog's summary of the log: messages per LCM channel, the
    skipped packets in all and per channel, and where the log stopped being readable."""
    log = DecodedLog(log_path)
    with open(out_path, "wb") as out:
        exporter = McapExporter(out)
        for channel, msg, t_ns in log:
            exporter.write_lcm(channel, msg, t_ns)
            for topic, view in foxglove_views(channel, msg):
                exporter.write_proto(topic, view, t_ns)
        exporter.finish()
    return log.summary()


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m services.tools.to_mcap", description=__doc__.split("\n\n")[0])
    p.add_argument("log", type=Path, help="lcm-log to convert")
    p.add_argument("-o", "--out", type=Path, default=None, help="MCAP file to write (default: LOG with .mcap)")
    ns = p.parse_args(argv)
    if not ns.log.is_file():
        print(f"to_mcap: {missing_file(ns.log)}", file=sys.stderr)
        return 2
    out = ns.out or ns.log.with_suffix(".mcap")
    t0 = time.perf_counter()
    try:
        result = convert(ns.log, out)
    except (OSError, ValueError) as exc:  # not an lcm-log at all
        print(f"to_mcap: {ns.log}: cannot read as an lcm-log ({exc})", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    if unreadable(ns.log, result):
        out.unlink(missing_ok=True)
        print(f"to_mcap: {unreadable(ns.log, result)}", file=sys.stderr)
        return 2
    size_mb = ns.log.stat().st_size / 1e6
    print(f"{out}: {sum(result['channels'].values())} messages on {len(result['channels'])} channels, "
          f"{skipped_text(result['skipped_channels'])}; {size_mb:.1f} MB of lcm-log in {wall:.1f} s "
          f"({size_mb / max(wall, 1e-9):.1f} MB/s)")
    if damaged(ns.log, result):
        print(f"to_mcap: {damaged(ns.log, result)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "to_mcap"))
