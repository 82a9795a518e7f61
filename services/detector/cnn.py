"""The project's own small CNN detector: a mask network, trained on simulator frames.

The network predicts a diver-probability map at 1/4 resolution (a light encoder with dilated context
and one skip connection). Boxes come from the map upsampled to full resolution, thresholded and split
into connected components. A box's confidence is the mean probability inside it, or, for a model with a
quality head (`diver_cnn_iou.pt`), the mean of its second map, trained to the IoU of the box the mask gives
(YOLOv7's objectness target), so that it estimates how good the box is. Weights are committed
(services/detector/weights/) with the command that made them (research.detector.train_cnn).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from services.detector import DEFAULT_WEIGHTS, IOU_WEIGHTS
from services.detector.backends import CnnConfig
from services.runtime.modelfile import ModelFileError, check_finite, verify_file, write_checksum

WEIGHTS_FORMAT = "aquatrack-diver-cnn-v1"


def conv(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, padding=dilation, dilation=dilation), nn.ReLU(inplace=True))


class DiverNet(nn.Module):
    """Mask logits, and with ``quality`` a second map of box-quality logits."""

    def __init__(self, width: int = 16, quality: bool = False):
        super().__init__()
        w = width
        self.enc1 = conv(3, w, stride=2)            # 1/2
        self.enc2 = conv(w, 2 * w, stride=2)        # 1/4
        self.enc3 = conv(2 * w, 3 * w, stride=2)    # 1/8
        self.context = nn.Sequential(conv(3 * w, 3 * w, dilation=2), conv(3 * w, 3 * w, dilation=4))
        self.fuse = conv(5 * w, 2 * w)
        self.head = nn.Conv2d(2 * w, 2 if quality else 1, 1)
        self.width, self.quality = width, quality

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, 3, H, W) in [0, 1]; returns logits (B, 1 or 2, H/4, W/4): the mask, then the quality."""
        x = x - 0.5
        e2 = self.enc2(self.enc1(x))
        e3 = self.context(self.enc3(e2))
        up = F.interpolate(e3, size=e2.shape[-2:], mode="bilinear", align_corners=False)
        return self.head(self.fuse(torch.cat([up, e2], dim=1)))


def to_tensor(rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.array(rgb, copy=True)).permute(2, 0, 1).float().div_(255.0)  # frames may be read-only


def boxes_from_probability(prob: np.ndarray, threshold: float, min_area_px: int,
                           score: np.ndarray | None = None) -> np.ndarray:
    """(N, 5) boxes x1, y1, x2, y2, confidence from a full-resolution probability map: the components of
    ``prob >= threshold``; the confidence is the mean of ``score`` (default ``prob``) over the component."""
    score = prob if score is None else score
    mask = (prob >= threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    for i in range(1, n):
        x, y, w, h, area = stats[i]
        if area >= min_area_px:
            out.append((x, y, x + w, y + h, float(score[labels == i].mean())))
    return np.array(out, dtype=float).reshape(-1, 5)


class CnnDetector:
    def __init__(self, weights: str | Path = DEFAULT_WEIGHTS, config: CnnConfig = CnnConfig(), threads: int = 1):
        self.model = load_weights(weights)
        self.config = config
        if config.cnn_boxes_from == "quality" and not self.model.quality:
            raise ModelFileError(f"{weights}: --cnn-boxes-from quality needs a model with a quality head "
                                 f"(e.g. {IOU_WEIGHTS.name})")
        torch.set_num_threads(threads)

    @torch.inference_mode()
    def maps(self, rgb: np.ndarray) -> list[np.ndarray]:
        """The full-resolution probability maps: the mask's, then (quality head) the box quality's."""
        logits = self.model(to_tensor(rgb).unsqueeze(0))[0].numpy()
        return [cv2.resize(1.0 / (1.0 + np.exp(-x)), (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_LINEAR)
                for x in logits]

    def detect(self, rgb: np.ndarray) -> np.ndarray:
        prob, *quality = self.maps(rgb)
        if self.config.cnn_boxes_from == "quality":
            prob = quality[0]
        return boxes_from_probability(prob, self.config.cnn_threshold, self.config.cnn_min_area_px,
                                      quality[0] if quality else None)


def save_weights(model: DiverNet, path: Path, meta: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.half() for k, v in model.state_dict().items()}  # float16 on disk: half the size
    tmp = path.with_suffix(".tmp")
    torch.save({"format": WEIGHTS_FORMAT, "width": model.width, "quality": model.quality, "state": state,
                "meta": meta}, tmp)
    tmp.replace(path)
    write_checksum(path)


def load_weights(path: str | Path) -> DiverNet:
    """The CNN from its weights file; ModelFileError (one line) for a missing, corrupt (checksum, NaN) or
    incompatible file."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: CNN weights not found (train them: python -m research.detector.train_cnn)")
    verify_file(path, "CNN weights")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        if payload.get("format") != WEIGHTS_FORMAT:
            raise ValueError(f"format {payload.get('format')!r}, expected {WEIGHTS_FORMAT!r}")
        state = {k: v.float() for k, v in payload["state"].items()}
        model = DiverNet(int(payload["width"]), bool(payload.get("quality", False)))  # files before the head: none
        model.load_state_dict(state)
    except Exception as exc:
        reason = (str(exc).strip().splitlines() or [""])[0]  # torch explains over many lines: the first
        raise ModelFileError(f"{path}: corrupt or incompatible CNN weights ({type(exc).__name__}: {reason})") from None
    check_finite(path, "CNN", state.values())
    return model.eval()
