"""Renders a labelled data set with the simulator and trains the CNN detector on the CPU.

    python -m research.detector.train_cnn --train-frames 2400 --epochs 14 --seed 1 \
        --out services/detector/weights/diver_cnn.pt

Frames vary robot depth and attitude, diver distance, bearing and heading, water clarity, turbidity,
light and fog (research.detector.dataset); 10% hold no diver. Augmentation: horizontal flips and
brightness/contrast jitter. Loss: per-pixel binary cross-entropy plus soft Dice on the 1/4-resolution
mask. At the end the held-out evaluation (research.detector.evaluate, another seed) runs and its
figures go into the weights' metadata with the command that made them. Without --out the weights go to
runs/diver_cnn.pt: the shipped detector (services/detector/weights/) changes only with that explicit --out.

    python -m research.detector.train_cnn --quality-head --degrade --out services/detector/weights/diver_cnn_iou.pt

adds the box-quality map, trained as YOLOv7's objectness (quality_targets), on frames that also carry
turbid-water blur and noise over a random half (research.detector.dataset.degraded_camera; results/study3/PLAN.md,
the section of the IoU-confidence CNN).

    python -m research.detector.train_cnn --quality-head --degrade --annotation-miss 0.5 \
        --out services/detector/weights/diver_cnn_biased.pt

is the same model trained on biased labels: half the divers in a blurred or noisy half go unlabelled, as an
annotator misses the divers turbid water hides (results/study3/PLAN.md, the biased-data section).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from research.detector.dataset import render_samples
from research.detector.evaluate import evaluate
from services.detector.backends import CnnConfig
from services.detector.cnn import DEFAULT_WEIGHTS, CnnDetector, DiverNet, boxes_from_probability, save_weights
from services.detector.sort import iou_matrix
from services.runtime.cli import OneLineParser, run_tool

ROOT = Path(__file__).resolve().parents[2]
ANNOTATOR_STREAM = 7
"""The biased annotator's generator is default_rng([seed, ANNOTATOR_STREAM]): independent of the frames' draws."""


def build_dataset(frames: int, seed: int, degrade: bool = False,
                  annotation_miss: float = 0.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Images (N, 240, 320, 3), 1/4-resolution masks (N, 1, 60, 80), true boxes (N, 4; NaN: out of view or
    unlabelled) and the count of labels dropped: a degraded diver (Sample.degraded) loses its label with probability
    ``annotation_miss`` (the biased annotator; draws from their own generator, so the frames do not change)."""
    images = np.zeros((frames, 240, 320, 3), np.uint8)
    masks = np.zeros((frames, 1, 60, 80), np.float32)
    boxes = np.full((frames, 4), np.nan, np.float32)
    annotator, dropped = np.random.default_rng([seed, ANNOTATOR_STREAM]), 0
    for i, s in enumerate(render_samples(frames, seed, degrade=degrade)):
        images[i] = s.rgb
        if s.degraded and annotator.random() < annotation_miss:
            dropped += 1
            continue
        masks[i, 0] = s.mask.reshape(60, 4, 80, 4).mean(axis=(1, 3))  # area average to 1/4 resolution
        if s.box is not None:
            boxes[i] = s.box
    return torch.from_numpy(images), torch.from_numpy(masks), torch.from_numpy(boxes), dropped


def augment(batch: torch.Tensor, masks: torch.Tensor, boxes: torch.Tensor,
            gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    x = batch.permute(0, 3, 1, 2).float() / 255.0
    flip = torch.rand(len(x), generator=gen) < 0.5
    x[flip], masks, boxes = x[flip].flip(-1), masks.clone(), boxes.clone()
    masks[flip] = masks[flip].flip(-1)
    boxes[flip] = torch.stack([x.shape[-1] - boxes[flip, 2], boxes[flip, 1], x.shape[-1] - boxes[flip, 0],
                               boxes[flip, 3]], dim=1)
    gain = 0.75 + 0.5 * torch.rand(len(x), 1, 1, 1, generator=gen)
    bias = 0.08 * (torch.rand(len(x), 1, 1, 1, generator=gen) - 0.5)
    return (x * gain + bias).clamp(0, 1), masks, boxes


def quality_targets(mask_logits: torch.Tensor, masks: torch.Tensor, boxes: torch.Tensor, size: tuple[int, int],
                    cnn: CnnConfig = CnnConfig()) -> torch.Tensor:
    """The quality map's targets, as YOLOv7's objectness (``tobj = iou.detach()``, gr = 1): over each frame's
    diver pixels (1/4-resolution mask >= 0.5) the IoU with the true box of the best box that the current mask
    gives at inference (full resolution ``size`` (H, W), ``boxes_from_probability``), 0 without one; 0 elsewhere."""
    prob = torch.sigmoid(F.interpolate(mask_logits.detach(), size=size, mode="bilinear", align_corners=False))
    ious = torch.zeros(len(masks))
    for i, box in enumerate(boxes.numpy()):
        if np.isnan(box).any():
            continue
        dets = boxes_from_probability(prob[i, 0].numpy(), cnn.cnn_threshold, cnn.cnn_min_area_px)
        if len(dets):
            ious[i] = float(iou_matrix(dets[:, :4], box[None])[:, 0].max())
    return (masks >= 0.5).float() * ious[:, None, None, None]


def loss_fn(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    bce = F.binary_cross_entropy_with_logits(logits, target, pos_weight=torch.tensor(3.0))
    prob = torch.sigmoid(logits)
    inter = (prob * target).sum(dim=(1, 2, 3))
    dice = 1 - (2 * inter + 1) / (prob.sum(dim=(1, 2, 3)) + target.sum(dim=(1, 2, 3)) + 1)
    return bce + dice.mean()


def quality_loss(quality_logits: torch.Tensor, target: torch.Tensor, diver: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of the quality map, the diver's pixels weighted 3 as the mask loss's positives."""
    return F.binary_cross_entropy_with_logits(quality_logits, target, weight=1.0 + 2.0 * diver)


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m research.detector.train_cnn", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--train-frames", type=int, default=2400)
    parser.add_argument("--epochs", type=int, default=14)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--learning-rate", type=float, default=3e-3)
    parser.add_argument("--width", type=int, default=8, help="channel width of the network")
    parser.add_argument("--seed", type=int, default=1, help="data and training seed")
    parser.add_argument("--eval-seed", type=int, default=9001, help="seed of the held-out evaluation frames")
    parser.add_argument("--eval-frames", type=int, default=300)
    parser.add_argument("--time-budget-s", type=float, default=800.0, help="stop training after this long")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--quality-head", action="store_true",
                        help="add the box-quality map, trained to the IoU of the mask's box (quality_targets)")
    parser.add_argument("--degrade", action="store_true",
                        help="training frames also carry blur and noise over a random half (dataset.degraded_camera)")
    parser.add_argument("--annotation-miss", type=float, default=0.0, metavar="P",
                        help="biased labels: a diver whose box centre is in the blurred or noisy half loses its label "
                             "with probability P (with --degrade; results/study3/PLAN.md, the biased-data section)")
    parser.add_argument("--out", type=Path, default=Path("runs/diver_cnn.pt"),
                        help=f"weights file (the shipped detector: --out {DEFAULT_WEIGHTS.relative_to(ROOT)})")
    ns = parser.parse_args(argv)
    if not 0.0 <= ns.annotation_miss <= 1.0:
        parser.error(f"--annotation-miss {ns.annotation_miss:g}: a probability, in [0, 1]")
    if ns.annotation_miss > 0 and not ns.degrade:
        parser.error("--annotation-miss drops the labels of degraded divers: it needs --degrade")
    ns.out.parent.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(ns.seed)
    torch.set_num_threads(ns.threads)
    t0 = time.perf_counter()
    images, masks, boxes, dropped = build_dataset(ns.train_frames, ns.seed, ns.degrade, ns.annotation_miss)
    print(f"rendered {len(images)} frames in {time.perf_counter() - t0:.0f} s, {dropped} labels dropped", flush=True)
    model = DiverNet(ns.width, ns.quality_head)
    opt = torch.optim.Adam(model.parameters(), lr=ns.learning_rate)
    steps = ns.epochs * ((len(images) + ns.batch_size - 1) // ns.batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=ns.learning_rate, total_steps=steps)
    gen = torch.Generator().manual_seed(ns.seed)
    t_train = time.perf_counter()
    for epoch in range(ns.epochs):
        order = torch.randperm(len(images), generator=gen)
        total = 0.0
        for start in range(0, len(order), ns.batch_size):
            idx = order[start:start + ns.batch_size]
            x, y, b = augment(images[idx], masks[idx], boxes[idx], gen)
            logits = model(x)
            loss = loss_fn(logits[:, :1], y)
            if ns.quality_head:
                loss = loss + quality_loss(logits[:, 1:], quality_targets(logits[:, :1], y, b, x.shape[-2:]),
                                           (y >= 0.5).float())
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
        print(f"epoch {epoch + 1}/{ns.epochs} loss {total / len(images):.4f} ({time.perf_counter() - t_train:.0f} s)",
              flush=True)
        if time.perf_counter() - t_train > ns.time_budget_s:
            print("time budget reached", flush=True)
            break
    train_s = time.perf_counter() - t0
    meta = {"command": "python -m research.detector.train_cnn " + " ".join(argv if argv is not None else sys.argv[1:]),
            "train_frames": ns.train_frames, "seed": ns.seed, "labels_dropped": dropped,
            "epochs_done": epoch + 1, "train_time_s": round(train_s)}
    save_weights(model.eval(), ns.out, meta)
    metrics = evaluate(CnnDetector(ns.out), ns.eval_frames, ns.eval_seed)
    save_weights(model, ns.out, {**meta, "evaluation": metrics})
    print(json.dumps({"out": str(ns.out), "bytes": ns.out.stat().st_size, **meta, "evaluation": metrics}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "train_cnn"))
