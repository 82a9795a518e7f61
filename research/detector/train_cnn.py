"""Renders a labelled data set with the simulator and trains the CNN detector on the CPU.

    python -m research.detector.train_cnn --train-frames 2400 --epochs 14 --seed 1 \
        --out services/detector/weights/diver_cnn.pt

Frames vary robot depth and attitude, diver distance, bearing and heading, water clarity, turbidity,
light and fog (research.detector.dataset); 10% hold no diver. Augmentation: horizontal flips and
brightness/contrast jitter. Loss: per-pixel binary cross-entropy plus soft Dice on the 1/4-resolution
mask. At the end the held-out evaluation (research.detector.evaluate, another seed) runs and its
figures go into the weights' metadata with the command that made them. Without --out the weights go to
runs/diver_cnn.pt: the shipped detector (services/detector/weights/) changes only with that explicit --out.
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
from services.detector.cnn import DEFAULT_WEIGHTS, CnnDetector, DiverNet, save_weights
from services.runtime.cli import run_tool

ROOT = Path(__file__).resolve().parents[2]


def build_dataset(frames: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    images = np.zeros((frames, 240, 320, 3), np.uint8)
    masks = np.zeros((frames, 1, 60, 80), np.float32)
    for i, s in enumerate(render_samples(frames, seed)):
        images[i] = s.rgb
        masks[i, 0] = s.mask.reshape(60, 4, 80, 4).mean(axis=(1, 3))  # area average to 1/4 resolution
    return torch.from_numpy(images), torch.from_numpy(masks)


def augment(batch: torch.Tensor, masks: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    x = batch.permute(0, 3, 1, 2).float() / 255.0
    flip = torch.rand(len(x), generator=gen) < 0.5
    x[flip], masks = x[flip].flip(-1), masks.clone()
    masks[flip] = masks[flip].flip(-1)
    gain = 0.75 + 0.5 * torch.rand(len(x), 1, 1, 1, generator=gen)
    bias = 0.08 * (torch.rand(len(x), 1, 1, 1, generator=gen) - 0.5)
    return (x * gain + bias).clamp(0, 1), masks


def loss_fn(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    bce = F.binary_cross_entropy_with_logits(logits, target, pos_weight=torch.tensor(3.0))
    prob = torch.sigmoid(logits)
    inter = (prob * target).sum(dim=(1, 2, 3))
    dice = 1 - (2 * inter + 1) / (prob.sum(dim=(1, 2, 3)) + target.sum(dim=(1, 2, 3)) + 1)
    return bce + dice.mean()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m research.detector.train_cnn", description=__doc__.split("\n\n")[0],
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
    parser.add_argument("--out", type=Path, default=Path("runs/diver_cnn.pt"),
                        help=f"weights file (the shipped detector: --out {DEFAULT_WEIGHTS.relative_to(ROOT)})")
    ns = parser.parse_args(argv)
    ns.out.parent.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(ns.seed)
    torch.set_num_threads(ns.threads)
    t0 = time.perf_counter()
    images, masks = build_dataset(ns.train_frames, ns.seed)
    print(f"rendered {len(images)} frames in {time.perf_counter() - t0:.0f} s", flush=True)
    model = DiverNet(ns.width)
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
            x, y = augment(images[idx], masks[idx], gen)
            loss = loss_fn(model(x), y)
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
            "train_frames": ns.train_frames, "seed": ns.seed, "epochs_done": epoch + 1, "train_time_s": round(train_s)}
    save_weights(model.eval(), ns.out, meta)
    metrics = evaluate(CnnDetector(ns.out), ns.eval_frames, ns.eval_seed)
    save_weights(model, ns.out, {**meta, "evaluation": metrics})
    print(json.dumps({"out": str(ns.out), "bytes": ns.out.stat().st_size, **meta, "evaluation": metrics}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "train_cnn"))
