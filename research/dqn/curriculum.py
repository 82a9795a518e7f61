"""The paper's three-stage training, one command, resumable:

    deploy/isolated-bus.sh .venv/bin/python -m research.dqn.curriculum --out runs/curriculum-h20 --history 20

1. PID with random setpoints drives the whole stack (services.launcher, pid_only), recorded by lcm-logger;
2. offline pre-training of the DQN from that log (research.dqn.pretrain);
3. stage 2: shared control, the DQN learning online, the outer region shrinking from 20% to 0 with
   random actions (p = 0.3) in it;
4. stage 3: the DQN alone (rl_only), still learning online.
Each stage writes its report folder and checkpoint under --out and is skipped when its checkpoint
exists (rerun the same command to resume after an interruption). The last checkpoint is the policy;
--ship copies it to services/dqn/policies/.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from research.gains import PRE_SEARCH_GAINS, pid_service_flags
from services.dqn.config import SHIPPED_POLICIES, shipped_policy
from services.dqn.core import ControllerConfig
from services.runtime.cli import OneLineParser, run_tool
from sim.diver import DEFAULT_SCENARIO, SCENARIOS


def run(cmd: list[str]) -> None:
    print("$ " + " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m research.dqn.curriculum", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="folder for stage reports and checkpoints")
    p.add_argument("--history", type=int, default=ControllerConfig.history, help="history size H")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, choices=sorted(SCENARIOS), help="diver scenario")
    p.add_argument("--stage1-frames", type=int, default=6000)
    p.add_argument("--pretrain-steps", type=int, default=30000)
    p.add_argument("--stage2-frames", type=int, default=30000)
    p.add_argument("--stage3-frames", type=int, default=60000)
    p.add_argument("--learning-rate", type=float, default=1e-4,
                   help="DQN step size for every stage (the paper's 1e-5 needs far longer runs than these)")
    p.add_argument("--ship", action="store_true", help="copy the final policy to services/dqn/policies/dqn_h<H>.pt")
    p.add_argument("--tensorboard", action="store_true", help="TensorBoard event files in each stage's report folder")
    ns = p.parse_args(argv)
    ns.out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    # on a terminal each stage shows the launcher's progress line (frame k/N, rate, reward); quiet in logs
    quiet = [] if sys.stdout.isatty() else ["--quiet"]
    launch = [py, "-m", "services.launcher", *quiet, "--scenario", ns.scenario, "--history", str(ns.history),
              "--extra", f"dqn:--learning-rate={ns.learning_rate}", *pid_service_flags(PRE_SEARCH_GAINS),
              *(["--tensorboard"] if ns.tensorboard else [])]
    t0 = time.perf_counter()
    stage1, pre, stage2, stage3 = (ns.out / n for n in ("stage1", "pretrained.pt", "stage2.pt", "stage3.pt"))
    if not (stage1 / "summary.json").is_file():
        run(launch + ["--mode", "pid_only", "--random-setpoints", "--training", "false", "--policy", "none",
                      "--frames", str(ns.stage1_frames), "--seed", str(ns.seed), "--report-dir", str(stage1)])
    if not pre.is_file():
        run([py, "-m", "research.dqn.pretrain", str(stage1 / "run.lcmlog"), "--out", str(pre), "--history",
             str(ns.history), "--steps", str(ns.pretrain_steps), "--learning-rate", str(ns.learning_rate),
             "--seed", str(ns.seed)])
    if not stage2.is_file():
        run(launch + ["--mode", "shared", "--policy", str(pre), "--save-policy", str(stage2), "--frames",
                      str(ns.stage2_frames), "--outer-margin-decay-frames", str(ns.stage2_frames), "--seed",
                      str(ns.seed + 1), "--report-dir", str(ns.out / "stage2"), "--no-record"])
    if not stage3.is_file():
        run(launch + ["--mode", "rl_only", "--policy", str(stage2), "--save-policy", str(stage3), "--frames",
                      str(ns.stage3_frames), "--seed", str(ns.seed + 2), "--report-dir", str(ns.out / "stage3"),
                      "--no-record"])
    summary = {stage: json.loads((ns.out / stage / "summary.json").read_text())["metrics"]
               for stage in ("stage1", "stage2", "stage3")}
    (ns.out / "curriculum.json").write_text(json.dumps({"argv": argv if argv is not None else sys.argv[1:],
                                                        "wall_s": time.perf_counter() - t0, "stages": summary}, indent=2))
    if ns.ship:
        SHIPPED_POLICIES.mkdir(exist_ok=True)
        shutil.copy(stage3, shipped_policy(ns.history))
        print(f"shipped {shipped_policy(ns.history)}")
    print(json.dumps({k: {m: v[m] for m in ("tracking_length", "immediate_reward_yaw", "immediate_reward_pitch")}
                      for k, v in summary.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "curriculum"))
