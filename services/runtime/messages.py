"""Building and reading the bus's image and detection messages, once for every producer (camera,
simulator, detector) and consumer (detector, video tool, tests)."""
from __future__ import annotations

import cv2
import numpy as np

import aquatrack
from services.runtime.errors import InputError


def image_message(rgb: np.ndarray, utime: int, frame_seq: int, jpeg_quality: int | None = None) -> aquatrack.image_t:
    """An RGB (H, W, 3) uint8 frame as image_t: rgb8, or JPEG of this quality [0..100] when given."""
    msg = aquatrack.image_t()
    msg.utime, msg.frame_seq = utime, frame_seq
    msg.height, msg.width = rgb.shape[:2]
    if jpeg_quality is None:
        msg.encoding, msg.data = aquatrack.image_t.ENCODING_RGB8, np.ascontiguousarray(rgb, np.uint8).tobytes()
    else:
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise ValueError("JPEG encoding failed")
        msg.encoding, msg.data = aquatrack.image_t.ENCODING_JPEG, buf.tobytes()
    msg.data_size = len(msg.data)
    return msg


def decode_image(msg: aquatrack.image_t, width: int | None = None, height: int | None = None) -> np.ndarray:
    """RGB (H, W, 3) uint8 of an image message, or InputError saying what is wrong with it; with width
    and height, an image of another size is wrong too."""
    if width is not None and (msg.width, msg.height) != (width, height):
        raise InputError(f"image is {msg.width}x{msg.height}, expected {width}x{height}")
    width, height = msg.width, msg.height
    if msg.data_size != len(msg.data) or not msg.data:
        raise InputError(f"empty or inconsistent image data ({len(msg.data)} bytes, data_size {msg.data_size})")
    if msg.encoding == aquatrack.image_t.ENCODING_RGB8:
        if width <= 0 or height <= 0 or len(msg.data) != width * height * 3:
            raise InputError(f"rgb8 image has {len(msg.data)} bytes, expected {width} x {height} x 3")
        return np.frombuffer(msg.data, np.uint8).reshape(height, width, 3)
    if msg.encoding == aquatrack.image_t.ENCODING_JPEG:
        bgr = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None or bgr.shape[:2] != (height, width):
            raise InputError(f"corrupt JPEG or a JPEG that is not {width}x{height}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    raise InputError(f"unknown image encoding {msg.encoding}")


def detection_list(boxes, utime: int, frame_seq: int, width: int, height: int, source: int) -> aquatrack.detection_list_t:
    """Rows (x1, y1, x2, y2, confidence) [px, px, px, px, -] as detection_list_t (class 0: the diver)."""
    msg = aquatrack.detection_list_t()
    msg.utime, msg.frame_seq, msg.image_width, msg.image_height, msg.source = utime, frame_seq, width, height, source
    for x1, y1, x2, y2, conf in boxes:
        d = aquatrack.detection_t()
        d.x1, d.y1, d.x2, d.y2, d.confidence, d.class_id = x1, y1, x2, y2, conf, 0
        msg.detections.append(d)
    msg.num_detections = len(msg.detections)
    return msg
