"""Detector + SORT tracker: camera frames (or oracle detections) to one filtered target box."""
from pathlib import Path

BACKENDS = ("oracle", "color", "cnn", "yolo")
"""Detector backends (--backend): oracle tracks the simulator's ORACLE_DETECTIONS; the others detect in
CAMERA_IMAGE frames."""
IMAGE_BACKENDS = BACKENDS[1:]
"""The backends that read CAMERA_IMAGE."""
DEFAULT_WEIGHTS = Path(__file__).with_name("weights") / "diver_cnn.pt"
"""The shipped CNN weights (made by research.detector.train_cnn); here, not in cnn.py, so that naming them
does not import torch (an oracle-backend detector starts without it)."""
IOU_WEIGHTS = DEFAULT_WEIGHTS.with_name("diver_cnn_iou.pt")
"""The second committed CNN: a box-quality head trained to the IoU of its box (YOLOv7's objectness), on frames with
blur and noise over a random half (research.detector.train_cnn --quality-head --degrade; study 3)."""
BIASED_WEIGHTS = DEFAULT_WEIGHTS.with_name("diver_cnn_biased.pt")
"""The third committed CNN: the IoU model's recipe on biased labels, half the divers in the blurred or noisy half
left unlabelled (research.detector.train_cnn --quality-head --degrade --annotation-miss 0.5; study 3)."""
