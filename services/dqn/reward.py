"""The paper's tracking reward, shared by both Q heads (eq. reward):

    r(t) = mu / (|x_c(t)| + mu) + lambda / (|y_c(t)| + lambda)

with x_c, y_c the target centre relative to the image centre, normalised to [-1, 1]. Each term is 1
when the target is centred on that axis. Optional extras: a detection-confidence term (the paper's
study 3) and a penalty when the target is lost.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.runtime.config import param


@dataclass(frozen=True)
class RewardConfig:
    mu: float = param(0.1, "sharpness of the x (yaw) term [-] (paper: 0.1)")
    lam: float = param(0.1, "sharpness of the y (pitch) term [-] (paper: 0.1)")
    confidence_weight: float = param(0.0, "weight of the detection-confidence term (study 3); 0 disables [-]")
    lost_penalty: float = param(-1.0, "reward of a frame with the target lost [-]")


def reward_terms(xc: float, yc: float, confidence: float, lost: bool, cfg: RewardConfig) -> tuple[float, float]:
    """(yaw term, pitch term). The shared reward is their sum; each axis is reported on its own.
    The confidence term, when enabled, is split evenly between the two."""
    yaw, pitch = reward_term_arrays(xc, yc, confidence, lost, cfg)
    return float(yaw), float(pitch)


def reward_term_arrays(xc, yc, confidence, lost, cfg: RewardConfig):
    """``reward_terms`` on floats or arrays of any shape (one source for the services and the batched
    research stack): (yaw terms, pitch terms)."""
    if type(lost) is bool or type(lost) is np.bool_:  # one frame: the plain conditional, no array overhead
        where = _scalar_where
    else:
        where = np.where
    bonus = 0.5 * cfg.confidence_weight * confidence
    return (where(lost, cfg.lost_penalty / 2, cfg.mu / (abs(xc) + cfg.mu) + bonus),
            where(lost, cfg.lost_penalty / 2, cfg.lam / (abs(yc) + cfg.lam) + bonus))


def _scalar_where(cond, a, b):
    return a if cond else b
