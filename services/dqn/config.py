"""The DQN's configuration and the controller's robot defaults, in a module of their own so that the
launcher can report them, and the ONNX policy run, without importing torch."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from services.runtime.config import param

ROBOT_DQN_DEFAULTS = dict(epsilon_start=0.2, epsilon_end=0.02, epsilon_decay_steps=20000, gamma=0.95)
"""DqnConfig values of the controller on the robot (service, pre-training, curriculum), where they differ
from the generic agent's: the shield explores in the outer region, so the agent's own epsilon starts
low; gamma 0.95 instead of the paper's 0.99, because with this simulator's 0.5 s actuation delay at 25
decisions/s the shorter horizon learned faster in our runs (results/learning_curves/)."""


@dataclass(frozen=True)
class DqnConfig:
    learning_rate: float = param(1e-5, "Adam step size eta [-] (paper: 1e-5)")
    gamma: float = param(0.99, "discount gamma [-] (paper: 0.99)")
    n_step: int = param(1, "steps n of the return a transition carries, r_k + gamma r_k+1 + ... + gamma^(n-1) r_k+n-1, "
                             "bootstrapped with gamma^n (Sutton and Barto 2018, section 7.1; Rainbow's n = 3) [steps] "
                             "(paper: 1)")
    tau: float = param(0.001, "soft target update theta_T <- tau theta_C + (1 - tau) theta_T [-] (paper: 0.001)")
    target_update_every: int = param(1, "learning steps between target updates [steps] (1 with the paper's tau)")
    batch_size: int = param(50, "minibatch size [transitions] (paper: 50)")
    replay_size: int = param(2000, "replay memory capacity [transitions] (paper: 2,000)")
    hidden_sizes: tuple[int, ...] = param((128, 128), "widths of the shared trunk layers [-] (the paper gives none; 128 x 128 "
                                          "for the 6 H inputs keeps the per-frame learning step cheap on a CPU)")
    dueling: bool = param(False, "dueling heads: Q_d(s, a) = V(s) + A_d(s, a) - mean_a A_d(s, a), one state value V "
                                 "shared by the heads (the action-branching dueling network, Tavakoli, Pardo and "
                                 "Kormushev 2018, BDQ) (paper: no)")
    learning_starts: int = param(200, "transitions stored before learning begins [steps]")
    train_every: int = param(1, "environment steps between learning phases [steps]")
    gradient_steps: int = param(1, "gradient steps per learning phase [-]")
    epsilon_start: float = param(1.0, "initial exploration probability [-]")
    epsilon_end: float = param(0.05, "final exploration probability [-]")
    epsilon_decay_steps: int = param(20000, "steps of linear epsilon decay [steps]")
    max_grad_norm: float = param(10.0, "gradient norm clip [-]; 0 disables")
    lr_decay_steps: int = param(0, "environment steps over which the step size falls linearly to 0; 0 keeps it [steps]")
    seed: int = param(0, "seed of torch, exploration and replay sampling [-]")


def network_of(payload: dict) -> dict:
    """The DqnConfig fields of the network a checkpoint (``DoubleDqnAgent.read_checkpoint``) was made with: its
    trunk widths and whether its heads are dueling (a checkpoint from before that field: not)."""
    config = payload["config"]
    return {"hidden_sizes": tuple(config["hidden_sizes"]), "dueling": bool(config.get("dueling", False))}


def bootstrap_discount(config: DqnConfig) -> float:
    """The discount of the bootstrapped value in a stored transition's target: gamma^n (one place, for the
    agent's torch update and the fused learner)."""
    return config.gamma ** config.n_step


PAPER_HISTORIES = (5, 10, 20, 30)
"""The history sizes H the paper compares; the project ships one policy for each."""
PAPER_BEST_HISTORY = 20
"""The history size the paper ranks best (H = 20): the controller's default, the studies' and benchmarks' DQN."""
SHIPPED_POLICIES = Path(__file__).with_name("policies")
"""Where the trained policies the project ships live (services/dqn/policies)."""


def shipped_policy(history: int) -> Path:
    """The shipped policy file for this history size (it may not exist)."""
    return SHIPPED_POLICIES / f"dqn_h{history}.pt"
