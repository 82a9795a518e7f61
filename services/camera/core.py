"""Pure core of the camera service (no LCM): a BGR frame from OpenCV -> image_t (resized, RGB or JPEG)."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

import aquatrack
from services.runtime import channels as ch
from services.runtime.config import param
from services.runtime.errors import InputError
from services.runtime.messages import image_message

ENCODINGS = ("rgb8", "jpeg")
"""Encodings the camera publishes."""


@dataclass(frozen=True)
class CameraConfig:
    source: str = param("0", "OpenCV source: a device index (V4L2), a GStreamer pipeline or RTSP URL, or a video file")
    rate_hz: float = param(ch.FRAME_RATE_HZ, "publish rate [Hz]")
    width_px: int = param(320, "published width [px]")
    height_px: int = param(240, "published height [px]")
    encoding: str = param("rgb8", "published encoding: rgb8 or jpeg", choices=ENCODINGS)
    jpeg_quality: int = param(90, "JPEG quality [0..100]")
    loop: bool = param(False, "restart a video file at its end (else the service stops there)")


class CameraCore:
    def __init__(self, config: CameraConfig):
        if config.encoding not in ENCODINGS:
            raise ValueError(f"unknown encoding {config.encoding!r}; valid: {', '.join(ENCODINGS)}")
        self.config = config
        self.frame_seq = 0

    def step(self, bgr: np.ndarray | None, utime: int) -> aquatrack.image_t:
        c = self.config
        if bgr is None or bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.size == 0:
            raise InputError("camera returned no usable frame")
        if bgr.shape[:2] != (c.height_px, c.width_px):
            bgr = cv2.resize(bgr, (c.width_px, c.height_px), interpolation=cv2.INTER_AREA)
        msg = image_message(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), utime, self.frame_seq,
                            c.jpeg_quality if c.encoding == "jpeg" else None)
        self.frame_seq += 1
        return msg
