"""A continuous-rate policy, as the learned controller's slot runs it on the bus (services.dqn --onnx) and the
batched engine runs it (research/engine): benchmark 2's PPO arm ("direct": the policy's action is the yaw and
pitch rate) and its residual arm ("residual": the tuned PID's rates plus a learned correction of at most
``bound`` of the rate limit), results/benchmark2/PLAN.md. One place for what the policy sees and what its action
means, for a batch of states and for one; exported policies act through onnxruntime, without torch.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from services.dqn import onnx_policy
from services.dqn.onnx_policy import open_model

FORMAT = "aquatrack-rate-policy-onnx-v1"
INPUT, OUTPUT = "observation", "action"
KINDS = ("direct", "residual")
"""direct: the action is the rate command; residual: the action corrects the PID's rate proposal."""


def observation(states, pid_rates, kind: str, rate_max) -> np.ndarray:
    """What the policy sees, (M, dim) float32: the DQN's history states (M, H x 6, as BatchDqn and HistoryState
    give them); a residual policy also sees
    the PID's yaw and pitch proposals of this frame (M, 2) [rad/s], over the rate limits ``rate_max`` (2,)."""
    states = np.asarray(states, np.float32)
    if kind == "direct":
        return states
    return np.concatenate([states, (np.asarray(pid_rates, float) / rate_max).astype(np.float32)], axis=1)


def observation_dim(history: int, features: int, kind: str) -> int:
    return history * features + (2 if kind == "residual" else 0)


def command_rates(action, pid_rates, kind: str, bound: float, rate_max) -> np.ndarray:
    """The yaw and pitch rate commands (M, 2) [rad/s] of the policy's actions (M, 2), each clipped to [-1, 1]:
    direct a x rate_max; residual the PID's rates + bound x a x rate_max, within the rate limits."""
    a = np.clip(np.asarray(action, float), -1.0, 1.0)
    if kind == "direct":
        return a * rate_max
    return np.clip(np.asarray(pid_rates, float) + bound * a * rate_max, -rate_max, rate_max)


class OnnxRatePolicy:
    """An exported rate policy (research.ppo.train writes it): ``actions(observations)`` in [-1, 1], its kind,
    bound and the controller settings it was trained with (``meta``, checked against ``expected_meta``)."""

    def __init__(self, path: Path | str, expected_meta: dict | None = None):
        self.path = Path(path)
        self.session, info = open_model(self.path, FORMAT, "python -m research.ppo.train", expected_meta)
        self.meta, self.kind, self.bound = info["meta"], info["kind"], float(info["bound"])
        self.observation_dim, self.steps = int(info["observation_dim"]), int(info["steps"])
        self.updates, self.last_loss = 0, float("nan")

    def actions(self, observations: np.ndarray) -> np.ndarray:
        obs = np.asarray(observations, np.float32).reshape(-1, self.observation_dim)
        return self.session.run([OUTPUT], {INPUT: obs})[0]

    def epsilon(self) -> float:
        return 0.0  # a fixed policy: DqnCore's statistics report no exploration


def exported_policy(path: Path | str, expected_meta: dict | None = None, seed: int = 0):
    """The policy of an exported file, whichever it is: a DQN's (services.dqn.onnx_policy.OnnxPolicy) or a rate
    policy (OnnxRatePolicy); what the DQN service's --onnx acts from."""
    _session, info = open_model(path, (onnx_policy.FORMAT, FORMAT),
                                "python -m services.dqn.export or python -m research.ppo.train", expected_meta)
    return OnnxRatePolicy(path, expected_meta) if info["format"] == FORMAT else onnx_policy.OnnxPolicy(path, expected_meta,
                                                                                                      seed)
