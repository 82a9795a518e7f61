"""Epsilon-greedy acting on per-head Q values, shared by the trained agent and the torch-free ONNX
policy (numpy only), so both draw exploration the same way."""
from __future__ import annotations

import numpy as np


def epsilon_greedy(qs: list[np.ndarray], n_actions: tuple[int, ...], epsilon: float,
                   rng: np.random.Generator) -> np.ndarray:
    """Actions [n, heads]: the argmax of each head's Q values [n, n_actions_d], each replaced with
    probability epsilon by a uniform draw, state by state and head by head (one state draws as a
    single-state call would)."""
    actions = np.stack([q.argmax(axis=1) for q in qs], axis=1)
    for row in actions:
        for d, n in enumerate(n_actions):
            if rng.random() < epsilon:
                row[d] = rng.integers(n)
    return actions
