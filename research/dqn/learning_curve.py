"""Learning curve of the DQN controller: the same cores as the bus stack, in one process, in lockstep
(research.harness.inprocess), learning online over one long run; a target lost for more than
--lost-frames in a row ends the episode and resets the scenario with the next seed.

    .venv/bin/python -m research.dqn.learning_curve --frames 90000 --gamma 0.95 --out results/learning_curves/gamma0.95

Writes episodes.csv (episode, first frame, tracking length [frames]), curve.png (tracking length over
frames with a rolling mean) and summary.json. For comparing learning settings quickly: no bus, no log,
about 1.5x the frames/s of the bus stack; the run is deterministic under its seeds.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from research.harness.inprocess import InProcessStack, StackConfig
from services.dqn.core import add_controller_args, controller_configs
from services.mux.core import MuxConfig
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import config_to_json

ROLLING_EPISODES = 20
"""Episodes in the rolling mean of the plot and of the summary's final figure."""


def run(stack: InProcessStack, frames: int, lost_frames: int, seed: int, log=None) -> list[tuple[int, int]]:
    """(first frame, tracking length) per finished episode; the unfinished last one is not counted.
    ``log``: a services.dqn.tensorboard.LearningLog that gets each episode's tracking length."""
    episodes, start, lost_run, episode_seed = [], 0, 0, seed
    for k in range(frames):
        tracks, _cmd, _status = stack.step()
        lost_run = lost_run + 1 if tracks.target_lost else 0
        if lost_run > lost_frames:
            episodes.append((start, k + 1 - start - lost_run))
            if log is not None:
                log.scalar("episode/tracking_length", episodes[-1][1], k + 1)
            start, lost_run, episode_seed = k + 1, 0, episode_seed + 1
            stack.sim.reset(episode_seed)
    return episodes


def plot(episodes: list[tuple[int, int]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    starts = np.array([s for s, _ in episodes])
    lengths = np.array([n for _, n in episodes], dtype=float)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(starts, lengths, ".", alpha=0.5, label="episode")
    if len(lengths) >= ROLLING_EPISODES:
        rolling = np.convolve(lengths, np.ones(ROLLING_EPISODES) / ROLLING_EPISODES, mode="valid")
        ax.plot(starts[ROLLING_EPISODES - 1:], rolling, label=f"mean of {ROLLING_EPISODES}")
    ax.set(xlabel="frame (start of episode)", ylabel="tracking length [frames]", title=title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m research.dqn.learning_curve", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="folder for episodes.csv, curve.png, summary.json")
    p.add_argument("--frames", type=int, default=90000, help="frames of the run")
    p.add_argument("--mode", default="rl_only", choices=("rl_only", "shared"), help="controller mode")
    p.add_argument("--policy", type=Path, default=None, help="DQN checkpoint to start from (not given: fresh weights)")
    p.add_argument("--lost-frames", type=int, default=50, help="frames lost in a row that end an episode")
    p.add_argument("--scenario", default="random", help="diver scenario")
    p.add_argument("--scenario-seed", type=int, default=0, help="seed of the first episode (then +1 per episode)")
    p.add_argument("--tensorboard", action="store_true", help="episode tracking lengths as TensorBoard events in OUT/tensorboard")
    add_controller_args(p)
    p.set_defaults(learning_rate=1e-4)
    ns = p.parse_args(argv)
    torch.set_num_threads(1)
    controller, dqn, reward = controller_configs(ns)
    stack_cfg = StackConfig(controller=controller, dqn=dqn, reward=reward, mux=MuxConfig(mode=ns.mode))
    stack = InProcessStack(stack_cfg)
    stack.sim.reset(ns.scenario_seed, ns.scenario)
    if ns.policy is not None:
        stack.dqn.agent.load(ns.policy, expected_meta=stack.dqn.meta, load_optimizer=False)
    t0 = time.perf_counter()
    log = None
    if ns.tensorboard:
        from services.dqn.tensorboard import LearningLog

        log = LearningLog(ns.out / "tensorboard")
    episodes = run(stack, ns.frames, ns.lost_frames, ns.scenario_seed, log)
    if log is not None:
        log.close()
    wall = time.perf_counter() - t0
    stack.close()
    ns.out.mkdir(parents=True, exist_ok=True)
    with open(ns.out / "episodes.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["episode", "first_frame", "tracking_length_frames"])
        writer.writerows((i, s, n) for i, (s, n) in enumerate(episodes))
    lengths = [n for _, n in episodes]
    summary = {"argv": argv if argv is not None else sys.argv[1:], "frames": ns.frames,
               "wall_s": round(wall, 1), "frames_per_s": round(ns.frames / wall, 1), "episodes": len(episodes),
               f"mean_tracking_length_last_{ROLLING_EPISODES}": float(np.mean(lengths[-ROLLING_EPISODES:])) if lengths else None,
               "longest_tracking_length": max(lengths) if lengths else None,
               "dqn": json.loads(config_to_json(dqn)), "reward": json.loads(config_to_json(reward))}
    (ns.out / "summary.json").write_text(json.dumps(summary, indent=2))
    if episodes:
        plot(episodes, ns.out / "curve.png", f"{ns.mode}, gamma {dqn.gamma}, lr {dqn.learning_rate:g}, H {controller.history}")
    print(json.dumps({k: summary[k] for k in ("episodes", f"mean_tracking_length_last_{ROLLING_EPISODES}",
                                              "longest_tracking_length", "wall_s")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "learning_curve"))
