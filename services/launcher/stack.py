"""What the launcher runs: each service's arguments for this run (the stack profile), the policy it
resolves, and the resolved settings that head every report."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from services.dqn.config import shipped_policy
from services.runtime.modelfile import sha256_of


def resolve_policy(ns: argparse.Namespace) -> Path | None:
    """--policy, else the shipped policy for this history size when there is one; None: fresh weights."""
    if ns.policy is None:
        shipped = shipped_policy(ns.history)
        return shipped if shipped.is_file() else None
    return None if str(ns.policy) == "none" else ns.policy


def policy_steps(policy: Path | None) -> int:
    """The training steps a .pt policy has taken (its epsilon schedule continues from them); 0 otherwise.
    Raises ValueError, naming the file, when it is not a readable checkpoint."""
    if policy is None or policy.suffix != ".pt" or not policy.is_file():
        return 0
    import torch

    try:
        payload = torch.load(policy, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds on foreign or truncated bytes
        raise ValueError(f"{policy}: not a readable checkpoint ({type(exc).__name__})") from None
    if not isinstance(payload, dict):
        raise ValueError(f"{policy}: not a checkpoint of this project")
    return int(payload.get("steps", 0))


def exploration_label(dqn: dict, steps: int) -> str:
    """The DQN's epsilon over the run as its schedule gives it, from the loaded policy's step count."""
    start, end, decay = dqn["epsilon_start"], dqn["epsilon_end"], dqn["epsilon_decay_steps"]
    if steps >= decay:
        return f"epsilon {end} throughout (the policy's {steps} steps are past the {decay}-step decay from {start})"
    now = start + steps / max(1, decay) * (end - start)
    return f"epsilon {now:.3g} -> {end} over the next {decay - steps} steps" + (
        f" (the policy has taken {steps} of the {decay}-step decay from {start})" if steps else "")


def resolved_config(ns: argparse.Namespace, policy: Path | None, services: dict[str, dict], steps: int = 0) -> dict:
    """The settings that decide what a run means, for the top of its report; a service's setting as
    its own parser resolved it (``services``: each process's flags, from the launcher's checks); ``steps``:
    the loaded policy's training steps."""
    dqn, mux = services["dqn"], services["mux"]
    dqn_runs = ns.mode != "pid_only"
    learning = dqn_runs and ns.training == "true"
    config = {"target": ns.target, "mode": ns.mode, "backend": ns.backend, "seed": ns.seed,
              "policy": (str(policy) if policy else "fresh weights") if dqn_runs else "none (PID only)",
              "policy_sha256": sha256_of(policy) if dqn_runs and policy and policy.is_file() else None,
              "history": ns.history if dqn_runs else None, "dqn_learning": learning,
              "dqn_exploration": (exploration_label(dqn, steps) if learning else "none (greedy)")
              if dqn_runs else "none",
              "shield_exploration": f"random actions with p = {mux['random_action_prob']} in the outer region"
              if ns.mode == "shared" and mux["random_action_prob"] > 0 else "none",
              "confidence_weight": dqn["confidence_weight"], "extra": list(ns.extra),
              "bus": {"1": "private network namespace", "ttl0": "host network, ttl=0"}.get(
                  os.environ.get("AQUATRACK_ISOLATED", ""), "host network")}
    if ns.target == "sim":
        sim = services["sim"]
        config.update({"scenario": ns.scenario, "frames": ns.frames, "clock": ns.clock, "hydro": sim["hydro"],
                       "faulty_flippers": list(ns.faulty_flipper), "angular_damping_scale": sim["angular_damping_scale"],
                       "buoyancy_coef": sim["buoyancy_coef"], "fog_region": sim["fog_region"],
                       "lost_limit_frames": ns.lost_limit_frames, "on_lost": ns.on_lost})
    if ns.replay is not None:
        config.update({"replay": str(ns.replay), "replay_speed": ns.replay_speed})
    return config
