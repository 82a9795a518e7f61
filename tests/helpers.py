"""Shared test helpers: start a service process, wait for its heartbeat."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np

from services.runtime import channels as ch
from services.runtime.bus import Bus
from tests.conftest import ROOT


def start_service(module: str, url: str, *args: str, env: dict | None = None) -> subprocess.Popen:
    full_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
    return subprocess.Popen([sys.executable, "-m", module, "--lcm-url", url, "--log-level", "WARNING", *args],
                            cwd=ROOT, env=full_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_for(bus: Bus, channel: str, predicate, timeout_s: float):
    """Handles the bus until a message on ``channel`` satisfies ``predicate``; returns it or None."""
    found = []

    def on_msg(msg):
        if not found and predicate(msg):
            found.append(msg)

    sub = bus.subscribe(channel, on_msg)
    deadline = time.monotonic() + timeout_s
    try:
        while not found and time.monotonic() < deadline:
            bus.handle(0.05)
    finally:
        bus.lcm.unsubscribe(sub)
    return found[0] if found else None


def wait_heartbeat(bus: Bus, service: str, timeout_s: float = 15.0, predicate=lambda hb: True):
    return wait_for(bus, ch.HEARTBEAT, lambda hb: hb.service == service and predicate(hb), timeout_s)


def tracks_msg(seq: int, xc: float = 0.2, yc: float = -0.1, area: float = 0.03, lost: bool = False,
               confidence: float = 0.9):
    """A track list with one target at (xc, yc) of the given area and confidence, 25 Hz timestamps."""
    import aquatrack

    msg = aquatrack.track_list_t()
    msg.utime = 1_000_000 + seq * 40_000
    msg.frame_seq = seq
    msg.image_width, msg.image_height = 320, 240
    msg.target_lost = lost
    msg.target_id = -1 if lost else 1
    msg.target_state = [0.0] * 5 if lost else [xc, yc, area, 1.0, confidence]
    msg.target_box = [0.0] * 4
    if not lost:
        t = aquatrack.track_t()
        t.id, t.state, t.rate, t.age, t.hits, t.hit_streak = 1, list(msg.target_state), [0.0] * 5, seq, seq, seq
        msg.tracks, msg.num_tracks = [t], 1
    return msg


def valid_message(channel: str, seq: int):
    """A valid message of ``channel``'s type for input-feeding tests."""
    spec = ch.channel(channel)
    if channel == ch.TRACKS:
        return tracks_msg(seq)
    if channel == ch.CAMERA_IMAGE:  # a 320x240 JPEG (small packets) with the diver's orange suit in view
        import numpy as np

        from services.runtime.messages import image_message

        rgb = np.full((240, 320, 3), (20, 85, 110), np.uint8)
        rgb[100:130, 140 + seq % 7:200 + seq % 7] = (230, 140, 30)
        return image_message(rgb, 1_000_000 + seq * 40_000, seq, jpeg_quality=80)
    msg = spec.msg_type()
    msg.utime = 1_000_000 + seq * 40_000
    if "frame_seq" in msg.__slots__:
        msg.frame_seq = seq
    if "valid" in msg.__slots__:
        msg.valid = True
    if channel in (ch.ORACLE_DETECTIONS, ch.DETECTIONS):
        import aquatrack

        msg.image_width, msg.image_height = 320, 240
        d = aquatrack.detection_t()
        d.x1, d.y1, d.x2, d.y2, d.confidence = 150.0 + seq % 7, 100.0, 190.0 + seq % 7, 130.0, 0.9
        msg.detections, msg.num_detections = [d], 1
    if channel == ch.SIM_CONTROL:  # a command cheap to apply (a reset re-renders the frame: at ~200 Hz the
        msg.command = msg.COMMAND_SET_FAULTS  # rendering simulator falls behind and the kernel drops packets)
    if channel == ch.ROBOT_CMD:
        msg.frame_seq = -1  # not frame-driven: a lockstep simulator applies it without stepping
    if channel == ch.ROBOT_STATE:
        msg.orientation_xyzw = [0.0, 0.0, 0.0, 1.0]  # a rotation (the zero quaternion is none)
    return msg


FLOAT32_EPS = float(np.finfo(np.float32).eps)


def float32_tolerance(expected, ulps: float = 64.0) -> float:
    """An absolute tolerance for float32 results computed by two different kernels (torch and onnxruntime,
    or two CPU code paths): ``ulps`` float32 epsilons of the largest magnitude compared. A sum of n products
    rounded in another order differs by up to about sqrt(n) eps of its largest term; 64 covers the 128-wide
    layers here with room, and stays a relative bound whatever the scale of the numbers."""
    return ulps * FLOAT32_EPS * max(1.0, float(np.max(np.abs(expected))))


def assert_float32_close(actual, expected, ulps: float = 64.0) -> None:
    actual, expected = np.asarray(actual, dtype=np.float64), np.asarray(expected, dtype=np.float64)
    gap, tol = float(np.max(np.abs(actual - expected))), float32_tolerance(expected, ulps)
    assert gap <= tol, f"max gap {gap:.3g} > {tol:.3g} ({ulps:g} float32 eps of max |expected| {np.max(np.abs(expected)):.4g})"
