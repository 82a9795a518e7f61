"""Detector backends: image (H, W, 3) uint8 RGB -> detections (N, 5) as x1, y1, x2, y2, confidence.

- ColorDetector: the OpenCV baseline: the diver's suit is orange-red, the water blue-green, so the
  score map is R - max(G, B); blobs above a threshold become boxes, scored by their mean contrast.
- CnnDetector: the project's own small CNN (services.detector.cnn), trained on simulator frames; its
  settings (CnnConfig) live here, torch-free, beside the other backends'.
- OnnxYoloDetector: a user-supplied YOLO ONNX model through OpenCV's dnn module, for the real robot.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from services.runtime.config import param
from services.runtime.modelfile import ModelFileError


@dataclass(frozen=True)
class ColorConfig:
    color_threshold: float = param(25.0, "smallest R - max(G, B) of a suit pixel [0..255]")
    color_min_area_px: int = param(12, "smallest blob kept [px]")
    color_full_contrast: float = param(120.0, "mean R - max(G, B) that scores confidence 1 [0..255]")


@dataclass(frozen=True)
class CnnConfig:
    cnn_threshold: float = param(0.5, "probability at or above which a pixel of the box map (cnn_boxes_from) belongs "
                                      "to a box [0..1]; a box's confidence is the mean of the mask (or a quality-head "
                                      "model's quality) inside it (study 3 lowers it to DetectorConfig.min_confidence, "
                                      "results/study3/PLAN.md)",
                                 minimum=0.0)
    cnn_min_area_px: int = param(12, "smallest box kept [px]", minimum=1)
    cnn_boxes_from: str = param("mask", "the map whose components at or above cnn_threshold are the boxes: mask, or "
                                        "quality (a quality-head model's IoU map, which then is also the confidence: "
                                        "boxes by their confidence, as YOLO's; results/study3/PLAN.md)",
                                choices=("mask", "quality"))


class ColorDetector:
    def __init__(self, config: ColorConfig = ColorConfig()):
        self.config = config
        self._kernel = np.ones((3, 3), np.uint8)

    def detect(self, rgb: np.ndarray) -> np.ndarray:
        c = self.config
        img = rgb.astype(np.int16)
        score = img[:, :, 0] - np.maximum(img[:, :, 1], img[:, :, 2])
        mask = (score > c.color_threshold).astype(np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._kernel)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        out = []
        for i in range(1, n):
            x, y, w, h, area = stats[i]
            if area < c.color_min_area_px:
                continue
            contrast = float(score[labels == i].mean())
            out.append((x, y, x + w, y + h, min(1.0, contrast / c.color_full_contrast)))
        return np.array(out, dtype=float).reshape(-1, 5)


def letterbox(rgb: np.ndarray, size: int) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Resizes keeping the aspect ratio and pads to size x size (grey 114, as YOLO does).
    Returns the padded image, the scale and the (left, top) padding."""
    h, w = rgb.shape[:2]
    scale = min(size / w, size / h)
    nw, nh = int(round(w * scale)), int(round(h * scale))
    resized = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR)
    left, top = (size - nw) // 2, (size - nh) // 2
    out = np.full((size, size, 3), 114, np.uint8)
    out[top:top + nh, left:left + nw] = resized
    return out, scale, (left, top)


@dataclass(frozen=True)
class YoloConfig:
    yolo_model: str = param("", "path of the YOLO ONNX model (YOLOv5/v7 [N, 5+C] or YOLOv8 [4+C, N] output)")
    yolo_input_size: int = param(640, "square network input size [px]")
    yolo_class_id: int = param(0, "class id of the target (the diver) [-]; -1 keeps all classes")
    yolo_conf_threshold: float = param(0.25, "smallest confidence kept [-]")
    yolo_nms_threshold: float = param(0.45, "IoU above which NMS suppresses a box [-]")
    yolo_layout: str = param("auto", "output layout: v5 ([N, 5+C], also v7), v8 ([4+C, N]) or auto (more anchors than rows)")


class OnnxYoloDetector:
    def __init__(self, config: YoloConfig):
        path = Path(config.yolo_model)
        if not config.yolo_model or not path.is_file():
            raise ModelFileError(f"YOLO ONNX model not found: {config.yolo_model!r} (set --yolo-model PATH)")
        try:
            self.net = cv2.dnn.readNetFromONNX(str(path))
        except cv2.error as exc:
            raise ModelFileError(f"{path}: not a loadable ONNX model: {str(exc).splitlines()[0] if str(exc) else exc}") from None
        self.config = config

    @staticmethod
    def decode(output: np.ndarray, conf_threshold: float, class_id: int, layout: str = "auto"):
        """(boxes cx, cy, w, h; scores; classes) from either output layout, in network pixels.
        YOLOv5/v7: [1, N, 5 + C] with objectness at 4; YOLOv8: [1, 4 + C, N] without objectness."""
        out = np.squeeze(output, axis=0)
        if out.ndim != 2:
            raise ValueError(f"unexpected YOLO output shape {output.shape}")
        if layout not in ("auto", "v5", "v8"):
            raise ValueError(f"unknown YOLO layout {layout!r}; valid: auto, v5, v8")
        v8 = layout == "v8" or (layout == "auto" and out.shape[0] < out.shape[1])  # anchors outnumber fields
        if v8:
            out = out.T
            boxes, class_scores = out[:, :4], out[:, 4:]
            classes = class_scores.argmax(axis=1)
            scores = class_scores[np.arange(len(out)), classes]
        else:
            boxes, objectness, class_scores = out[:, :4], out[:, 4], out[:, 5:]
            classes = class_scores.argmax(axis=1) if class_scores.shape[1] else np.zeros(len(out), int)
            scores = objectness * (class_scores[np.arange(len(out)), classes] if class_scores.shape[1] else 1.0)
        keep = scores >= conf_threshold
        if class_id >= 0:
            keep &= classes == class_id
        return boxes[keep], scores[keep], classes[keep]

    def detect(self, rgb: np.ndarray) -> np.ndarray:
        c = self.config
        padded, scale, (left, top) = letterbox(rgb, c.yolo_input_size)
        blob = cv2.dnn.blobFromImage(padded, 1 / 255.0, (c.yolo_input_size, c.yolo_input_size), swapRB=False)
        self.net.setInput(blob)
        boxes, scores, _ = self.decode(self.net.forward(), c.yolo_conf_threshold, c.yolo_class_id, c.yolo_layout)
        return nms_to_image(boxes, scores, c.yolo_conf_threshold, c.yolo_nms_threshold, scale, (left, top),
                            rgb.shape[1], rgb.shape[0])


def nms_to_image(boxes_cxcywh: np.ndarray, scores: np.ndarray, conf_threshold: float, nms_threshold: float,
                 scale: float, pad: tuple[int, int], width: int, height: int) -> np.ndarray:
    """Non-maximum suppression (OpenCV), then undo the letterbox into image pixels, clipped."""
    if len(scores) == 0:
        return np.empty((0, 5))
    xywh = np.column_stack([boxes_cxcywh[:, 0] - boxes_cxcywh[:, 2] / 2, boxes_cxcywh[:, 1] - boxes_cxcywh[:, 3] / 2,
                            boxes_cxcywh[:, 2], boxes_cxcywh[:, 3]])
    keep = cv2.dnn.NMSBoxes(xywh.tolist(), scores.astype(float).tolist(), conf_threshold, nms_threshold)
    keep = np.array(keep, dtype=int).reshape(-1)
    left, top = pad
    x1 = np.clip((xywh[keep, 0] - left) / scale, 0, width)
    y1 = np.clip((xywh[keep, 1] - top) / scale, 0, height)
    x2 = np.clip((xywh[keep, 0] + xywh[keep, 2] - left) / scale, 0, width)
    y2 = np.clip((xywh[keep, 1] + xywh[keep, 3] - top) / scale, 0, height)
    return np.column_stack([x1, y1, x2, y2, scores[keep]])
