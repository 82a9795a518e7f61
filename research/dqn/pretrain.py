"""Offline pre-training of the DQN from lcm-logs recorded under PID control: the log is the data set.

    python -m research.dqn.pretrain runs/stage1/run.lcmlog --out pre.pt --steps 30000 --history 20

The log is replayed in its recorded order through the same DqnCore the service runs (TRACKS build the
history state and score the reward; PID_SPEED and the executed ROBOT_CMD fill in speed and action),
so the transitions are exactly those the online agent would have stored. Then ``--steps`` gradient
steps run over the replay memory, and the checkpoint is written atomically.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import lcm
import torch

import aquatrack
from services.dqn.core import DqnCore, add_controller_args, controller_configs
from services.runtime import channels as ch
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import replace


def replay_logs(core: DqnCore, logs: list[Path]) -> int:
    """Feeds the logs' TRACKS, PID_SPEED and ROBOT_CMD to the core; returns the transitions stored."""
    handlers = {ch.TRACKS: (aquatrack.track_list_t, core.step), ch.PID_SPEED: (aquatrack.speed_cmd_t, core.on_speed),
                ch.ROBOT_CMD: (aquatrack.robot_cmd_t, core.on_executed)}
    for path in logs:
        for event in lcm.EventLog(str(path), "r"):
            entry = handlers.get(event.channel)
            if entry is None:
                continue
            msg_type, handler = entry
            try:
                msg = msg_type.decode(event.data)
            except ValueError:
                continue  # a packet of another type on the channel
            handler(msg)
    return core.agent.memory.size


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m research.dqn.pretrain", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("logs", type=Path, nargs="+", help="lcm-logs recorded under PID control")
    parser.add_argument("--out", type=Path, required=True, help="checkpoint to write")
    parser.add_argument("--steps", type=int, default=30000, help="offline gradient steps after the replay")
    parser.add_argument("--threads", type=int, default=1)
    add_controller_args(parser)
    parser.set_defaults(replay_size=200_000)
    ns = parser.parse_args(argv)
    torch.set_num_threads(ns.threads)
    controller, dqn, reward = controller_configs(ns)
    controller = replace(controller, training=True, stage=1)
    dqn = replace(dqn, learning_starts=10**12)  # no learning while replaying
    core = DqnCore(controller, dqn, reward)
    t0 = time.perf_counter()
    stored = replay_logs(core, ns.logs)
    if stored < dqn.batch_size:
        raise SystemExit(f"only {stored} transitions in {ns.logs}: record a longer stage-1 log")
    for _ in range(ns.steps):
        core.agent.learn_step()
    core.agent.save(ns.out, meta=core.meta)
    print(json.dumps({"out": str(ns.out), "transitions": stored, "steps": ns.steps, "loss": core.agent.last_loss,
                      "time_s": round(time.perf_counter() - t0, 1)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "pretrain"))
