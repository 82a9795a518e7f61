"""Bus shell of the learned controller: TRACKS, PID_SPEED and ROBOT_CMD in (and PID_RATE for a residual rate
policy, which acts once the frame's PID proposal is in); DQN_RATE and LEARNER_STATS out.

Checkpoints (atomic) every --save-every-steps learning steps and at shutdown when --save-path is set;
--checkpoint loads a policy at start (a missing or corrupt file is a clear error, not a silent fresh
start); --onnx acts from an exported policy through onnxruntime, without importing torch, for the robot's
computer (never learning): a DQN's (services.dqn.export; greedy or epsilon) or a rate policy (research.ppo.train:
benchmark 2's PPO and residual arms, services/dqn/rate_policy.py).
"""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

from services.dqn.config import network_of
from services.dqn.core import CONTROLLER_CONFIGS, DqnCore, add_controller_args, policy_meta
from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.config import replace
from services.runtime.service import ServiceRunner, bus_from_args, parse_config, run_service, service_parser

NAME = "dqn"
log = logging.getLogger("aquatrack.dqn")


def build(bus: Bus, core: DqnCore, save_path: Path | None, save_every_steps: int, save_replay: bool,
          tensorboard_dir: Path | None = None) -> ServiceRunner:
    runner = ServiceRunner(NAME, bus)
    last_saved = [core.agent.steps]
    learning_log = None
    if tensorboard_dir is not None:
        from services.dqn.tensorboard import LearningLog

        learning_log = LearningLog(tensorboard_dir)
        runner.add_shutdown(learning_log.close)
    frames = [0]

    def save() -> None:
        if save_path is not None:
            core.agent.save(save_path, include_replay=save_replay, meta=core.meta)
            last_saved[0] = core.agent.steps
            log.info("checkpoint %s at %d steps", save_path, core.agent.steps)

    waiting: dict[int, object] = {}  # a residual rate policy's frames whose PID proposal is not in yet

    def on_tracks(msg) -> None:
        if core.rate_kind == "residual" and not msg.target_lost and not core.has_pid(msg.frame_seq):
            waiting[msg.frame_seq] = msg
            for seq in [k for k in waiting if k < msg.frame_seq - 8]:  # the PID never answered: dropped
                del waiting[seq]
            return
        act(msg)

    def on_pid(msg) -> None:
        core.on_pid(msg)
        if msg.frame_seq in waiting:
            act(waiting.pop(msg.frame_seq))

    def act(msg) -> None:
        rate_cmd, stats = core.step(msg)
        bus.publish(ch.DQN_RATE, rate_cmd)
        bus.publish(ch.LEARNER_STATS, stats)
        core.learn()
        frames[0] += 1
        if learning_log is not None:
            learning_log.on_frame(frames[0], stats, rate_cmd)
        if save_every_steps and core.agent.steps - last_saved[0] >= save_every_steps:
            save()

    bus.subscribe(ch.TRACKS, on_tracks)
    bus.subscribe(ch.PID_SPEED, core.on_speed)
    bus.subscribe(ch.ROBOT_CMD, core.on_executed)
    bus.subscribe(ch.PID_RATE, on_pid)  # a residual rate policy's input; kept by every core (a few floats)
    if core.config.training:
        runner.add_shutdown(save)
    return runner


def build_parser() -> argparse.ArgumentParser:
    """Every flag of the service: what its create() parses, and what the launcher checks its arguments
    against before it starts anything."""
    parser = service_parser(NAME, "Centralized two-head double DQN for yaw and pitch rates.")
    parser.add_argument("--checkpoint", type=Path, default=None, help="policy to load at start")
    parser.add_argument("--onnx", type=Path, default=None,
                        help="act from this exported policy (a DQN's or a rate policy) with onnxruntime, no torch "
                             "(needs --training false)")
    parser.add_argument("--save-path", type=Path, default=None, help="where to write checkpoints")
    parser.add_argument("--save-every-steps", type=int, default=5000, help="checkpoint period [steps]; 0: only at exit")
    parser.add_argument("--save-replay", action="store_true", help="store the replay memory in checkpoints")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--tensorboard-dir", type=Path, default=None,
                        help="write TensorBoard event files (loss, mean Q per head, epsilon, reward per axis) here")
    add_controller_args(parser)
    return parser


def create(argv=None) -> ServiceRunner:
    parser = build_parser()
    ns, configs = parse_config(parser, CONTROLLER_CONFIGS, argv)
    if ns.onnx is not None:
        if configs[0].training or ns.checkpoint is not None or ns.save_path is not None:
            parser.error("--onnx acts from a fixed policy: give --training false and no --checkpoint/--save-path")
        from services.dqn.rate_policy import exported_policy

        core = DqnCore(*configs, exported_policy(ns.onnx, policy_meta(configs[0]), configs[1].seed))
        log.info("acting from %s (onnxruntime; %s; %d steps of training)", ns.onnx,
                 f"rate policy, {core.rate_kind}" if core.rate_kind else "DQN", core.agent.steps)
    else:
        import torch

        torch.set_num_threads(ns.threads)
        if ns.checkpoint is not None:  # the network is the checkpoint's (trunk widths, dueling heads), as it was trained
            from services.dqn.agent import DoubleDqnAgent

            configs = (configs[0], replace(configs[1], **network_of(DoubleDqnAgent.read_checkpoint(ns.checkpoint))),
                       configs[2])
        core = DqnCore(*configs)
    if ns.checkpoint is not None:
        meta = core.agent.load(ns.checkpoint, expected_meta=core.meta)  # raises a clear error on mismatch
        log.info("loaded %s (%d steps, meta %s)", ns.checkpoint, core.agent.steps, meta)
    if configs[0].training:
        core.agent.prepare_learning()
    runner = build(bus_from_args(ns), core, ns.save_path, ns.save_every_steps, ns.save_replay, ns.tensorboard_dir)
    runner.apply_args(ns)
    return runner


if __name__ == "__main__":
    raise SystemExit(run_service(create))
