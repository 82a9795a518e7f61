"""The camera service publishes a video file's frames at the set size, rate and encoding."""
import time

import cv2
import numpy as np
import pytest

import aquatrack
from services.camera.core import CameraConfig, CameraCore
from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.errors import InputError
from tests.helpers import start_service


def test_core_resizes_and_encodes():
    core = CameraCore(CameraConfig(width_px=160, height_px=120))
    bgr = np.zeros((480, 640, 3), np.uint8)
    bgr[:, :, 2] = 200  # red in BGR
    msg = core.step(bgr, 5)
    assert (msg.width, msg.height, msg.frame_seq, msg.data_size) == (160, 120, 0, 160 * 120 * 3)
    assert np.frombuffer(msg.data, np.uint8).reshape(120, 160, 3)[0, 0].tolist() == [200, 0, 0]  # RGB
    jpeg = CameraCore(CameraConfig(encoding="jpeg")).step(bgr, 6)
    assert jpeg.encoding == aquatrack.image_t.ENCODING_JPEG
    assert cv2.imdecode(np.frombuffer(jpeg.data, np.uint8), cv2.IMREAD_COLOR).shape == (240, 320, 3)
    with pytest.raises(InputError):
        core.step(None, 7)
    assert core.step(bgr, 8).frame_seq == 1  # a failed grab does not use up a sequence number


def test_camera_service_publishes_a_video_file(udpm_url, tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (640, 480))
    for k in range(10):
        writer.write(np.full((480, 640, 3), 20 * k, np.uint8))
    writer.release()
    bus = Bus(udpm_url)
    images = []
    bus.subscribe(ch.CAMERA_IMAGE, images.append)
    cam = start_service("services.camera", udpm_url, "--source", str(path), "--rate-hz", "50")
    deadline = time.monotonic() + 30
    while cam.poll() is None and time.monotonic() < deadline:
        bus.handle(0.05)
    while bus.handle(0.1):
        pass
    assert cam.wait(timeout=5) == 0  # the file ended: the service stopped by itself
    assert [m.frame_seq for m in images] == list(range(10))
    assert all((m.width, m.height) == (320, 240) for m in images)
    gaps = np.diff([m.utime for m in images]) / 1e6
    assert 0.01 < np.median(gaps) < 0.04  # ~50 Hz


def test_unopenable_source_is_a_clear_error(udpm_url):
    cam = start_service("services.camera", udpm_url, "--source", "/nonexistent/video.mp4")
    out, _ = cam.communicate(timeout=30)
    assert cam.returncode != 0 and "cannot open source" in out
