"""Study 2's pilots (results/study2/PLAN.md, its section of 2026-12-25), before its main chains:

- ``ladder``: each change's severity ladder (research/engine/model_changes.py LADDERS), the frozen starting policy
  greedy on the held-out trials (10 x 9,000 frames, seeds 31,500 + j) per rung and on the nominal robot, all side
  by side on the batched engine; a rung qualifies when the policy's 250-frame loss rate is at least twice the
  nominal's (counted from one event when the nominal has none) or its mean immediate reward is 0.1 or more below
  the nominal's; each ladder's condition is its first qualifying rung (none: the condition is dropped).
- ``learning-rate``: 2 chains x 3 trials on the nominal robot at the paper's 1e-5 and at 1e-4 (study 2's chain
  trials, the replay carried), the held-out objective after the third trial against the start; 1e-5 stays unless
  it moves the objective by less than its between-chain spread while 1e-4 moves it by more than its own.

The starting policy: ``--start-arm DIR``, benchmark 2's arm 2 (its arm.json), the seed whose validation objective is
the median of its seeds (the lower median, by objective then seed), or ``--start FILE``.

    .venv/bin/python -m research.studies.study2_pilots ladder --start-arm results/benchmark2/dqn-paper \\
        --out results/study2/pilot-ladder
    .venv/bin/python -m research.studies.study2_pilots learning-rate --start-arm results/benchmark2/dqn-paper \\
        --out results/study2/pilot-learning-rate
"""
from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from research.engine.model_changes import LADDERS, NOMINAL
from research.harness.bus import rel
from research.studies import study2
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.modelfile import sha256_of

ROOT = Path(__file__).resolve().parents[2]
REWARD_DROP = 0.1
LOSS_FACTOR = 2.0
LEARNING_RATES = (1e-5, 1e-4)
PILOT_CHAINS, PILOT_TRIALS = 2, 3


def median_seed_policy(arm_dir: Path) -> tuple[Path, int]:
    """The arm's seed whose validation objective is the (lower) median of its seeds', and its best checkpoint."""
    runs = json.loads((arm_dir / "arm.json").read_text())["runs"]
    ranked = sorted(runs, key=lambda r: (tuple(r["best_objective"]), r["seed"]))
    chosen = ranked[(len(ranked) - 1) // 2]
    out = Path(chosen["out"]) if Path(chosen["out"]).is_absolute() else ROOT / chosen["out"]
    return out / "stage3.pt", int(chosen["seed"])


def qualifies(rung: dict, nominal: dict) -> dict:
    """The plan's rule for one rung against the nominal robot (``study2.endpoint`` figures): 250-frame rate at least
    LOSS_FACTOR x the nominal's (one event in the nominal's hours when it had none), or the reward REWARD_DROP
    below it."""
    n = nominal["loss_250"]
    base = n["per_hour"] if n["events"] else 1.0 / n["hours"]
    by_loss = rung["loss_250"]["per_hour"] >= LOSS_FACTOR * base
    by_reward = rung["reward"] <= nominal["reward"] - REWARD_DROP
    return {"by_loss": bool(by_loss), "by_reward": bool(by_reward), "qualifies": bool(by_loss or by_reward)}


def ladder(start: Path, cfg: study2.Study2Config) -> dict:
    rungs = [NOMINAL] + [name for steps in LADDERS.values() for name, _o, _why in steps]
    figures = {name: study2.endpoint(r) for name, r in zip(rungs, study2.records_per_change(start, rungs, cfg))}
    nominal = figures[NOMINAL]
    out: dict = {"nominal": nominal, "ladders": {}}
    for change, steps in LADDERS.items():
        rows = [{"rung": name, "overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in overrides.items()},
                 "why": why, **figures[name], **qualifies(figures[name], nominal)} for name, overrides, why in steps]
        chosen = next((r["rung"] for r in rows if r["qualifies"]), None)
        out["ladders"][change] = {"rungs": rows, "condition": chosen}
    return out


def ladder_report(result: dict, start: Path, cmd: str, cfg: study2.Study2Config) -> str:
    n = result["nominal"]
    lines = ["# Study 2's severity ladders (PLAN.md, 2026-12-25)", "", f"    {cmd}", "",
             f"The frozen starting policy `{rel(start)}` (sha256 {sha256_of(start)[:16]}...) greedy on {cfg.held_out_trials} "
             f"held-out trials x {cfg.held_out_frames:,} frames (seeds {study2.HELD_OUT_SEED0} + j) per rung, the batched "
             f"engine. Nominal robot: reward {n['reward']:.4f}, 250-frame losses {n['loss_250']['events']} "
             f"({n['loss_250']['per_hour']:.2f}/h). A rung qualifies at {LOSS_FACTOR:g}x the nominal's 250-frame rate "
             "(counted from one event when the nominal has none) or a reward 0.1 below the nominal's.", "",
             "| ladder | rung | why | reward | 250-frame losses/h [Garwood] | qualifies (losses / reward) |",
             "|---|---|---|---|---|---|"]
    for change, lad in result["ladders"].items():
        for r in lad["rungs"]:
            l250 = r["loss_250"]
            lines.append(f"| {change} | {r['rung']} | {r['why']} | {r['reward']:.4f} | {l250['per_hour']:.2f} "
                         f"[{l250['ci95'][0]:.2f}, {l250['ci95'][1]:.2f}] ({l250['events']}) | "
                         f"{'yes' if r['qualifies'] else 'no'} ({'yes' if r['by_loss'] else 'no'} / "
                         f"{'yes' if r['by_reward'] else 'no'}) |")
    lines += ["", "Each ladder's condition: " + "; ".join(
        f"{c}: {lad['condition'] or 'none qualifies, dropped'}" for c, lad in result["ladders"].items()) + ".", ""]
    return "\n".join(lines)


def learning_rate(start: Path, cfg: study2.Study2Config, out: Path) -> dict:
    """PILOT_CHAINS x PILOT_TRIALS chain trials on the nominal robot per learning rate; per chain the held-out
    objective (reward, 250-frame rate) after the last trial minus the start's."""
    base = dataclasses.replace(cfg, chains=PILOT_CHAINS, trials=PILOT_TRIALS)
    start_figures = study2.endpoint(study2.snapshot_records([start], NOMINAL, base)[0])
    result: dict = {"start": start_figures, "rates": {}}
    for lr in LEARNING_RATES:
        c = dataclasses.replace(base, learning_rate=lr)
        last = []
        for chain in range(c.chains):
            policy = start
            for t in range(c.trials):
                folder = out / f"lr{lr:g}" / f"chain{chain}" / f"trial{t}"
                study2.chain_trial(policy, folder, NOMINAL, chain, t, c)
                policy = folder / "policy.pt"
            last.append(policy)
        figures = [study2.endpoint(r) for r in study2.snapshot_records(last, NOMINAL, c)]
        moves = [f["reward"] - start_figures["reward"] for f in figures]
        result["rates"][f"{lr:g}"] = {"reward_change": moves, "mean": float(np.mean(moves)),
                                      "spread": float(np.std(moves, ddof=1)) if len(moves) > 1 else 0.0,
                                      "loss_250_per_hour": [f["loss_250"]["per_hour"] for f in figures]}
    slow, fast = (result["rates"][f"{lr:g}"] for lr in LEARNING_RATES)
    switch = abs(slow["mean"]) < slow["spread"] and abs(fast["mean"]) > fast["spread"]
    result["learning_rate"] = LEARNING_RATES[1] if switch else LEARNING_RATES[0]
    return result


def learning_rate_report(result: dict, start: Path, cmd: str) -> str:
    lines = ["# Study 2's learning-rate pilot (PLAN.md, 2026-12-25)", "", f"    {cmd}", "",
             f"{PILOT_CHAINS} chains x {PILOT_TRIALS} trials on the nominal robot from `{rel(start)}`, the replay carried; "
             f"the held-out reward after the last trial minus the start's ({result['start']['reward']:.4f}).", "",
             "| learning rate | reward change per chain | mean | between-chain SD | 250-frame losses/h after |",
             "|---|---|---|---|---|"]
    for lr, r in result["rates"].items():
        lines.append(f"| {lr} | {', '.join(f'{x:+.4f}' for x in r['reward_change'])} | {r['mean']:+.4f} | "
                     f"{r['spread']:.4f} | {', '.join(f'{x:.2f}' for x in r['loss_250_per_hour'])} |")
    lines += ["", f"**The main chains run at {result['learning_rate']:g}** (1e-4 only if 1e-5 moved the objective by less "
              "than its spread while 1e-4 moved it by more than its own).", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m research.studies.study2_pilots", description=__doc__.split("\n\n")[0])
    p.add_argument("pilot", choices=("ladder", "learning-rate"))
    start = p.add_mutually_exclusive_group()
    start.add_argument("--start-arm", type=Path, help="benchmark 2's arm 2 folder: its median-validation seed")
    start.add_argument("--start", type=Path, help="the starting policy file")
    p.add_argument("--out", type=Path, default=None, help="default runs/study2-pilot-<pilot>[-quick]")
    p.add_argument("--quick", action="store_true", help="toy sizes (study2.QUICK); the shipped policy set's when no start")
    argv = sys.argv[1:] if argv is None else list(argv)
    ns = p.parse_args(argv)
    cfg = study2.QUICK if ns.quick else study2.Study2Config()
    try:
        if ns.start_arm is not None:
            policy, _seed = median_seed_policy(ns.start_arm)
        elif ns.start is not None:
            policy = ns.start
        elif ns.quick:
            policy, _seed = study2.selected_policy(study2.POLICY_SET)
        else:
            raise ValueError("give --start-arm (benchmark 2's arm 2) or --start")
        if not policy.is_file():
            raise ValueError(f"no starting policy {rel(policy)}")
    except (OSError, ValueError, KeyError) as exc:
        print(f"study2_pilots: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    out = ns.out or ROOT / "runs" / f"study2-pilot-{ns.pilot}{'-quick' if ns.quick else ''}"
    out.mkdir(parents=True, exist_ok=True)
    cmd = "python -m research.studies.study2_pilots " + " ".join(argv)
    if ns.pilot == "ladder":
        result = ladder(policy, cfg)
        text = ladder_report(result, policy, cmd, cfg)
    else:
        result = learning_rate(policy, cfg, out)
        text = learning_rate_report(result, policy, cmd)
    (out / "pilot.json").write_text(json.dumps({"start": rel(policy), "start_sha256": sha256_of(policy), **result},
                                               indent=1))
    (out / "report.md").write_text(text)
    print(f"study2_pilots: report {rel(out / 'report.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "study2_pilots"))
