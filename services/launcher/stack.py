"""What the launcher runs: each service's arguments for this run (the stack profile), the policy it
resolves, and the resolved settings that head every report."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from services.dqn.defaults import ROBOT_DQN_DEFAULTS
from services.mux.core import MuxConfig
from services.runtime.modelfile import sha256_of
from sim.params import FLIPPERS

SHIPPED_POLICIES = Path(__file__).resolve().parents[1] / "dqn" / "policies"


def resolve_policy(ns: argparse.Namespace) -> Path | None:
    """--policy, else the shipped policy for this history size when there is one; None: fresh weights."""
    if ns.policy is None:
        shipped = SHIPPED_POLICIES / f"dqn_h{ns.history}.pt"
        return shipped if shipped.is_file() else None
    return None if str(ns.policy) == "none" else ns.policy


def service_args(ns: argparse.Namespace) -> dict[str, list[str]]:
    policy = resolve_policy(ns)
    # frames older than this are stale where time is real (the robot, the realtime simulator); lockstep
    # and dry runs (replays) keep only the order checks
    frame_lag_s = 0.2 if (ns.clock == "realtime" or ns.target == "robot") and ns.replay is None else 0.0
    faulty = ["true" if f in ns.faulty_flipper else "false" for f in FLIPPERS]
    args = {
        "sim": ["--clock", ns.clock, "--max-frames", str(ns.frames), "--scenario", ns.scenario, "--seed", str(ns.seed),
                "--mode", "oracle" if ns.backend == "oracle" else "render", "--flipper-faulty", *faulty, "--hydro", ns.hydro,
                "--angular-damping-scale", str(ns.angular_damping_scale), "--buoyancy-coef", str(ns.buoyancy_coef),
                "--fog-region", ns.fog_region, "--log-level", "INFO"],
        "detector": ["--backend", ns.backend, "--log-level", "INFO", "--max-frame-lag-s", str(frame_lag_s)],
        "pid": ["--random-setpoints", str(ns.random_setpoints).lower(), "--seed", str(ns.seed), "--log-level", "INFO"],
        "dqn": ["--history", str(ns.history), "--training", ns.training, "--seed", str(ns.seed),
                "--confidence-weight", str(ns.confidence_weight), "--log-level", "INFO"]
               + ([("--onnx" if policy.suffix == ".onnx" else "--checkpoint"), str(policy)] if policy else [])
               + (["--save-path", str(ns.save_policy)] if ns.save_policy else [])
               + (["--tensorboard-dir", str(ns.report_dir / "tensorboard")] if ns.tensorboard else []),
        "spiral": ["--log-level", "INFO"],
        "camera": ["--source", ns.camera_source, "--log-level", "INFO"],
        "mux": ["--mode", ns.mode, "--seed", str(ns.seed), "--outer-margin-start", str(ns.outer_margin_start),
                "--outer-margin-decay-frames", str(ns.outer_margin_decay_frames), "--log-level", "INFO",
                # lockstep: wait for every live controller (a dead one is skipped after 3 misses), so a
                # loaded machine slows the run instead of changing it; realtime: a frame's budget
                "--input-wait-s", "0.5" if ns.clock == "lockstep" else "0.03", "--max-frame-lag-s", str(frame_lag_s)],
    }
    for item in ns.extra:
        name, _, arg = item.partition(":")
        if name not in args:
            raise SystemExit(f"--extra {item!r}: unknown service {name!r}; valid: {', '.join(args)}")
        args[name].append(arg)
    return args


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
