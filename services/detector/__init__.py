"""Detector + SORT tracker: camera frames (or oracle detections) to one filtered target box."""
