"""Detector + SORT tracker: camera frames (or oracle detections) to one filtered target box."""

BACKENDS = ("oracle", "color", "cnn", "yolo")
"""Detector backends (--backend): oracle tracks the simulator's ORACLE_DETECTIONS; the others detect in
CAMERA_IMAGE frames."""
IMAGE_BACKENDS = BACKENDS[1:]
"""The backends that read CAMERA_IMAGE."""
