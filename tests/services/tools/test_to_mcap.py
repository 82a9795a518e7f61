"""lcm-log -> MCAP: the counts of every channel, every JSON message valid against its generated
schema, images, annotations and the pose readable with Foxglove's schemas."""
from __future__ import annotations

import base64
import json
import subprocess
import sys
from collections import Counter

import cv2
import lcm
import numpy as np
import pytest

import aquatrack
from services.runtime.channels import CHANNELS
from tests.conftest import ROOT
from tests.replay.harness import LOGS

pytest.importorskip("mcap")
jsonschema = pytest.importorskip("jsonschema")
from mcap.reader import make_reader  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory  # noqa: E402

from services.tools.to_mcap import convert, json_schema  # noqa: E402


def read_mcap(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        rows = []
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                rows.append((channel.topic, schema, json.loads(message.data)))
            else:
                rows.append((channel.topic, schema, DecoderFactory().decoder_for("protobuf", schema)(message.data)))
    return summary, rows


def lcm_counts(path) -> tuple[Counter, list]:
    counts, events = Counter(), []
    for event in lcm.EventLog(str(path), "r"):
        if event.channel in CHANNELS:
            counts[event.channel] += 1
            events.append((event.channel, CHANNELS[event.channel].msg_type.decode(event.data)))
    return counts, events


def test_render_log_converts_with_counts_schemas_images_and_annotations(tmp_path):
    log = LOGS / "sim_render_jpeg.lcmlog"
    out = tmp_path / "run.mcap"
    result = convert(log, out)
    counts, events = lcm_counts(log)
    _summary, rows = read_mcap(out)
    topics = Counter(topic for topic, _s, _m in rows)
    assert {c: topics[c] for c in counts} == dict(counts) == result["channels"]
    validators = {}
    for _topic, schema, msg in rows:
        if schema.encoding == "jsonschema":
            if schema.name not in validators:
                validators[schema.name] = jsonschema.Draft202012Validator(json.loads(schema.data))
            validators[schema.name].validate(msg)
    assert {"aquatrack.image_t", "aquatrack.track_list_t", "aquatrack.robot_cmd_t"} <= set(validators)
    images = [m for t, _s, m in rows if t == "/camera/image"]
    assert len(images) == counts["CAMERA_IMAGE"] and images[0].format == "jpeg"
    assert cv2.imdecode(np.frombuffer(images[0].data, np.uint8), cv2.IMREAD_COLOR).shape == (240, 320, 3)
    raw_image = next(m for t, _s, m in rows if t == "CAMERA_IMAGE")
    assert base64.b64decode(raw_image["data"]) == images[0].data
    detections = [m for c, m in events if c == "DETECTIONS"]
    boxes = [m for t, _s, m in rows if t == "/camera/detections"]
    assert [len(b.points) for b in boxes] == [m.num_detections for m in detections]
    first = next((d, b) for d, b in zip(detections, boxes) if d.num_detections)
    d0, p0 = first[0].detections[0], first[1].points[0]
    corners = [c for p in p0.points for c in (p.x, p.y)]
    assert corners == pytest.approx([d0.x1, d0.y1, d0.x2, d0.y1, d0.x2, d0.y2, d0.x1, d0.y2])
    tracks = [m for c, m in events if c == "TRACKS"]
    targets = [m for t, _s, m in rows if t == "/camera/target"]
    seen = [(t, a) for t, a in zip(tracks, targets) if not t.target_lost]
    assert seen and all(len(a.points) == 1 and a.texts[0].text == f"target {t.target_id}" for t, a in seen)
    states = [m for c, m in events if c == "ROBOT_STATE"]
    poses = [m for t, _s, m in rows if t == "/robot/pose"]
    assert len(poses) == len(states) and poses[-1].pose.position.z == pytest.approx(states[-1].position_m[2])
    assert poses[-1].timestamp.seconds * 10**6 + poses[-1].timestamp.nanos // 1000 == states[-1].utime


def test_raw_rgb8_images_become_foxglove_raw_images(tmp_path):
    log = tmp_path / "rgb.lcmlog"
    img = aquatrack.image_t()
    img.utime, img.width, img.height, img.encoding = 1_500_000, 4, 2, aquatrack.image_t.ENCODING_RGB8
    img.data = bytes(range(24))
    img.data_size = len(img.data)
    writer = lcm.EventLog(str(log), "w", overwrite=True)
    writer.write_event(1_500_000, "CAMERA_IMAGE", img.encode())
    writer.close()
    convert(log, tmp_path / "rgb.mcap")
    _summary, rows = read_mcap(tmp_path / "rgb.mcap")
    raw = next(m for t, _s, m in rows if t == "/camera/image")
    assert (raw.width, raw.height, raw.encoding, raw.step, raw.data) == (4, 2, "rgb8", 12, bytes(range(24)))


def test_generated_schema_follows_the_lcm_type():
    schema = json_schema(aquatrack.track_list_t)
    props = schema["properties"]
    assert props["target_state"] == {"type": "array", "items": {"type": "number"}, "minItems": 5, "maxItems": 5}
    assert props["tracks"]["items"] == {"$ref": "#/$defs/track_t"} and "maxItems" not in props["tracks"]
    assert schema["$defs"]["track_t"]["properties"]["id"] == {"type": "integer"}
    assert props["target_lost"] == {"type": "boolean"}
    assert json_schema(aquatrack.image_t)["properties"]["data"] == {"type": "string", "contentEncoding": "base64"}


def test_launcher_writes_run_mcap_beside_the_lcmlog(udpm_url, tmp_path):
    run = subprocess.run([sys.executable, "-m", "services.launcher", "--lcm-url", udpm_url, "--quiet", "--mode",
                          "pid_only", "--frames", "100", "--mcap", "--report-dir", str(tmp_path / "run")], cwd=ROOT,
                         capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stderr[-2000:]
    counts, _events = lcm_counts(tmp_path / "run" / "run.lcmlog")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["mcap"]["channels"] == dict(counts) and counts["TRACKS"] >= 100
    _s, rows = read_mcap(tmp_path / "run" / "run.mcap")
    assert Counter(t for t, _s, _m in rows)["TRACKS"] == counts["TRACKS"]
