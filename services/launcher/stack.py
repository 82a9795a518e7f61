"""What the launcher runs: each service's arguments for this run (the stack profile), the policy it
resolves, and the resolved settings that head every report."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from services.dqn.config import ROBOT_DQN_DEFAULTS, shipped_policy
from services.mux.core import MuxConfig
from services.runtime.modelfile import sha256_of


def resolve_policy(ns: argparse.Namespace) -> Path | None:
    """--policy, else the shipped policy for this history size when there is one; None: fresh weights."""
    if ns.policy is None:
        shipped = shipped_policy(ns.history)
        return shipped if shipped.is_file() else None
    return None if str(ns.policy) == "none" else ns.policy


def extra_value(ns: argparse.Namespace, service: str, flag: str, default):
    """The last --extra SERVICE:--flag=value for a flag, else the default."""
    value = default
    for item in ns.extra:
        name, _, arg = item.partition(":")
        key, _, text = arg.partition("=")
        if name == service and key == "--" + flag.replace("_", "-"):
            value = type(default)(text)
    return value


def resolved_config(ns: argparse.Namespace, policy: Path | None) -> dict:
    """The settings that decide what a run means, for the top of its report."""
    dqn_runs = ns.mode != "pid_only"
    learning = dqn_runs and ns.training == "true"
    eps = {k: extra_value(ns, "dqn", k, ROBOT_DQN_DEFAULTS[k]) for k in ("epsilon_start", "epsilon_end",
                                                                        "epsilon_decay_steps")}
    random_p = extra_value(ns, "mux", "random_action_prob", MuxConfig().random_action_prob)
    config = {"target": ns.target, "mode": ns.mode, "backend": ns.backend, "seed": ns.seed,
              "policy": (str(policy) if policy else "fresh weights") if dqn_runs else "none (PID only)",
              "policy_sha256": sha256_of(policy) if dqn_runs and policy and policy.is_file() else None,
              "history": ns.history if dqn_runs else None, "dqn_learning": learning,
              "dqn_exploration": (f"epsilon {eps['epsilon_start']} -> {eps['epsilon_end']} over "
                                  f"{eps['epsilon_decay_steps']} steps" if learning else "none (greedy)")
              if dqn_runs else "none",
              "shield_exploration": f"random actions with p = {random_p} in the outer region"
              if ns.mode == "shared" and random_p > 0 else "none",
              "confidence_weight": ns.confidence_weight, "extra": list(ns.extra),
              "bus": {"1": "private network namespace", "ttl0": "host network, ttl=0"}.get(
                  os.environ.get("AQUATRACK_ISOLATED", ""), "host network")}
    if ns.target == "sim":
        config.update({"scenario": ns.scenario, "frames": ns.frames, "clock": ns.clock, "hydro": ns.hydro,
                       "faulty_flippers": list(ns.faulty_flipper), "angular_damping_scale": ns.angular_damping_scale,
                       "buoyancy_coef": ns.buoyancy_coef, "fog_region": ns.fog_region,
                       "lost_limit_frames": ns.lost_limit_frames, "on_lost": ns.on_lost})
    if ns.replay is not None:
        config.update({"replay": str(ns.replay), "replay_speed": ns.replay_speed})
    return config
