"""Benchmark 2's evaluation and report (results/benchmark2/PLAN.md sections 5, 8 and 11): every arm's trained
seeds on the common evaluation trials, the statistics the plan fixes, the decision.

    .venv/bin/python -m research.studies.benchmark2_evaluation --arm pid=results/benchmark2/pid \\
        --arm dqn-paper=results/benchmark2/dqn-paper --arm residual=results/benchmark2/residual \\
        --best dqn-paper --out results/benchmark2/evaluation
    .venv/bin/python -m research.studies.benchmark2_evaluation --quick ...   # toy sizes

An arm is a folder its command wrote: the PID arm's search seeds (``seed<S>/best.json``, one gain set each) or a
learned arm's ``arm.json`` (benchmark2 paper-dqn, ppo, residual; each seed's best checkpoint on validation). Per
level (L0 and C5+2, the family), 60 trials x 45,000 frames on the batched engine, greedy, trial i on evaluation
seed 40,500 + i run by the arm's seed i mod K (section 8); and the arm's selected seed (the lowest validation
objective) on the same trials. ``--best`` names the best learned arm, which must be the one the validation
ranks first (section 7: named before the evaluation). Trials on disk with the same policies and settings are
reused. Writes OUT/evaluation.json and OUT/report.md.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from research import loss_events as le
from research.engine.levels import BENCHMARK2_TRAINING_LEVELS, level_world
from research.engine.trials import batched_continuing_trials
from research.harness.bus import rel
from services.pid.core import PidConfig, gains_of
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import replace
from services.runtime.modelfile import sha256_of
from services.runtime.provenance import read_json

ROOT = Path(__file__).resolve().parents[2]
EVAL_SEED0 = 40_500
"""PLAN.md section 9: evaluation trial i runs seed 40,500 + i."""
TRIALS, FRAMES = 60, 45_000
"""PLAN.md section 8: per arm and level."""
QUICK_TRIALS, QUICK_FRAMES = 4, 300
LEVELS = BENCHMARK2_TRAINING_LEVELS
"""L0 (the reference) and the family's qualifying level C5+2 (PLAN.md's dated section after raising step 2)."""
FAMILY = ("C5+2",)
LEARNED_ARMS = ("dqn-paper", "dqn-best-shot", "residual", "ppo")
"""PLAN.md section 5: the comparison family's four learned arms (m counts them all, run or not)."""
PLAN_SEEDS = {"pid": tuple(range(41_001, 41_006)), "learned": tuple(range(10, 20))}
"""PLAN.md: the PID arm's five search seeds, every learned arm's ten training seeds."""
PRIMARY = "250"
WIN_RATIO = 0.5
"""PLAN.md section 1: a win is the best learned arm at most 0.5x the PID's control-caused rate, the interval's upper
limit below 1."""


@dataclass
class Arm:
    """An arm's seeds: per seed its validation objective and its controller (a policy file, or PID gains)."""
    name: str
    seeds: list[int]
    objectives: list[list[float]]
    policies: list[Path] = field(default_factory=list)
    gains: list[dict] = field(default_factory=list)

    @property
    def selected(self) -> int:
        """Index of the seed with the lowest validation objective (the lower seed among equals)."""
        return min(range(len(self.seeds)), key=lambda i: (tuple(self.objectives[i]), self.seeds[i]))

    def controller_key(self, i: int) -> str:
        return sha256_of(self.policies[i]) if self.policies else json.dumps(self.gains[i], sort_keys=True)


class ArmError(ValueError):
    """An arm folder that cannot be evaluated; the message is the one line to print."""


def load_arm(name: str, folder: Path) -> Arm:
    """The arm a folder holds: a learned arm's arm.json (every seed trained), or the PID arm's search seeds."""
    arm_json = folder / "arm.json"
    if arm_json.is_file():
        runs = json.loads(arm_json.read_text())["runs"]
        policies = []
        for r in runs:
            out = Path(r["out"]) if Path(r["out"]).is_absolute() else ROOT / r["out"]
            best = out / ("policy.onnx" if r["best_checkpoint"].endswith(".onnx") else "stage3.pt")
            if not best.is_file():
                raise ArmError(f"{rel(folder)}: seed {r['seed']}'s policy {rel(best)} is missing")
            policies.append(best)
        return Arm(name, [r["seed"] for r in runs], [r["best_objective"] for r in runs], policies=policies)
    searches = sorted(folder.glob("seed*/search.json.gz"))
    if not searches:
        raise ArmError(f"{rel(folder)}: neither an arm.json (a learned arm with every seed trained) nor PID searches "
                       "(seed<S>/search.json.gz)")
    gains, objectives = [], []
    for s in searches:
        best = read_json(s)["best"]
        gains.append(gains_of(best))
        objectives.append(best["validation"]["objective"])
    return Arm(name, [int(s.parent.name[4:]) for s in searches], objectives, gains=gains)


def evaluate(arm: Arm, level: str, out: Path, trials: int, frames: int, selected: bool = False) -> list[dict]:
    """The arm's trials at ``level`` (trial i by seed i mod K, or all by the selected seed), reused from
    OUT/<level>/<arm>[-selected].json when made with the same controllers and settings."""
    k = len(arm.seeds)
    rows = [arm.selected if selected else i % k for i in range(trials)]
    key = {"level": level, "frames": frames, "seeds": [EVAL_SEED0 + i for i in range(trials)],
           "controllers": [arm.controller_key(j) for j in rows]}
    path = out / level / f"{arm.name}{'-selected' if selected else ''}.json"
    if path.is_file():
        saved = json.loads(path.read_text())
        if saved["key"] == key:
            return saved["trials"]
    records: list[dict | None] = [None] * trials
    world = level_world(level)
    for j in sorted(set(rows)):  # one controller's trials side by side (a batch runs one policy or PID)
        idx = [i for i in range(trials) if rows[i] == j]
        seeds = [EVAL_SEED0 + i for i in idx]
        if arm.policies:
            got = batched_continuing_trials(arm.policies[j], 20, seeds, frames, world=world)
        else:
            got = batched_continuing_trials(None, 20, seeds, frames, mode="pid_only", world=world,
                                            pid=replace(PidConfig(), **arm.gains[j]))
        for i, record in zip(idx, got):
            records[i] = {**record, "arm_seed": arm.seeds[j]}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": key, "trials": records}))
    return records


def clusters(records: list[dict], cause: str) -> list[list[tuple[int, float]]]:
    """loss_events' arm: per arm seed its trials' (250-frame events of ``cause``, hours); cause all or control."""
    by_seed: dict[int, list] = {}
    for r in records:
        e = r["loss_events"][PRIMARY]
        events = e["events"] if cause == "all" else r["loss_causes"][PRIMARY]["control"]
        by_seed.setdefault(r["arm_seed"], []).append((events, e["exposure_frames"] / le.FRAMES_PER_HOUR))
    return [by_seed[s] for s in sorted(by_seed)]


def per_trial_rates(records: list[dict]) -> np.ndarray:
    return np.array([r["loss_causes"][PRIMARY]["control"] / (r["loss_events"][PRIMARY]["exposure_frames"]
                                                             / le.FRAMES_PER_HOUR) for r in records])


def level_statistics(records: dict[str, list[dict]], selected: dict[str, list[dict]], qualifying: bool) -> dict:
    """PLAN.md section 5 at one level: each arm's rates (mean of per-seed rates with t intervals, all-cause beside
    control-caused); at a qualifying level each learned arm against the PID (primary: all seeds against all;
    selected against selected; paired by evaluation seed), Holm over the family's LEARNED_ARMS (an arm not run
    counts with p = 1), each interval at Holm's level for its comparison."""
    arms = {}
    for name, recs in records.items():
        row = {}
        for cause in ("control", "all"):
            arm = clusters(recs, cause)
            mean, ci = le.rate_over_seeds(arm)
            row[cause] = {"mean_of_seed_rates": mean, "t_ci95": list(ci), "seed_rates": le.seed_rates(arm).tolist(),
                          "pooled": le.pooled_rate(arm)}
        row["cv2_between_seeds"] = le.overdispersion(clusters(recs, "control"))[1]
        arms[name] = row
    out: dict = {"arms": arms, "comparisons": {}}
    if not qualifying or "pid" not in records:
        return out
    pid = clusters(records["pid"], "control")
    p = {n: two_sided_p(clusters(records[n], "control"), pid) if n in records else 1.0 for n in LEARNED_ARMS}
    p = {n: (v if math.isfinite(v) else 1.0) for n, v in p.items()}
    adjusted = dict(zip(p, le.holm(list(p.values()))))
    order = sorted(p, key=lambda n: p[n])
    for n in (n for n in LEARNED_ARMS if n in records):
        confidence = 1 - 0.05 / (len(order) - order.index(n))  # Holm's level at this comparison's step
        test = clusters(records[n], "control")
        ratio, ci, df = le.rate_ratio_over_seeds(test, pid, confidence)
        sel_ratio, sel_ci = le.rate_ratio_wald(clusters(selected[n], "control"), clusters(selected["pid"], "control"),
                                               confidence)
        paired = le.paired_rate_difference(per_trial_rates(records[n]), per_trial_rates(records["pid"]), confidence)
        out["comparisons"][n] = {"ratio": ratio, "ci": list(ci), "confidence": confidence, "df": df, "p": p[n],
                                 "p_holm": adjusted[n], "selected_ratio": sel_ratio, "selected_ci": list(sel_ci),
                                 "paired_difference_per_h": paired[0], "paired_ci": list(paired[1]),
                                 "decision": decision(ratio, ci)}
    return out


def two_sided_p(test_arm, ref_arm) -> float:
    """The p value of rate_ratio_over_seeds' log-scale Welch t test of RR = 1."""
    from scipy import stats

    ratio, (lo, hi), df = le.rate_ratio_over_seeds(test_arm, ref_arm, 0.95)
    if not (math.isfinite(lo) and math.isfinite(hi) and ratio > 0):
        return float("nan")
    se = (math.log(hi) - math.log(lo)) / (2 * stats.t.ppf(0.975, df))
    return float(2 * stats.t.sf(abs(math.log(ratio)) / se, df))


def decision(ratio: float, ci) -> str:
    """PLAN.md section 1's reading of the primary comparison."""
    lo, hi = ci
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "no decision: an arm without events or with one seed"
    if ratio <= WIN_RATIO and hi < 1:
        return f"win: at most {WIN_RATIO}x the PID's rate, the interval below 1"
    if hi < 1:
        return "better than the PID, not the goal's 0.5x"
    if lo > 1:
        return f"worse than the PID: a ratio below {lo:.2f} is excluded"
    return f"not shown either way: a ratio below {lo:.2f} is excluded"


def best_on_validation(arms: dict[str, Arm]) -> str | None:
    """PLAN.md section 7: the learned arm with the lowest mean per-seed validation objective (250-frame events)."""
    learned = {n: a for n, a in arms.items() if n in LEARNED_ARMS}
    return min(learned, key=lambda n: np.mean([o[0] for o in learned[n].objectives])) if learned else None


def report(results: dict, cmd: str) -> str:
    lines = ["# Benchmark 2: the evaluation (PLAN.md sections 5 and 8)", "", f"    {cmd}", "",
             f"{results['trials']} trials x {results['frames']:,} frames per arm and level, evaluation seeds "
             f"{EVAL_SEED0} + i, trial i by the arm's seed i mod K; greedy, fixed weights, on the batched engine. The "
             f"best learned arm, named on validation before these trials: **{results['best']}**. Holm's family: "
             f"m = {results['m']} (the four learned arms x the qualifying level).", ""]
    for level, s in results["levels"].items():
        lines += [f"## {level}{' (qualifying)' if level in FAMILY else ' (reference)'}", "",
                  "| arm | seeds | control-caused 250-frame losses/h: mean of seed rates [t interval] | all causes | "
                  "between-seed c_s^2 |", "|---|---|---|---|---|"]
        for name, row in s["arms"].items():
            c, a = row["control"], row["all"]
            lines.append(f"| {name} | {len(c['seed_rates'])} | {c['mean_of_seed_rates']:.2f} [{c['t_ci95'][0]:.2f}, "
                         f"{c['t_ci95'][1]:.2f}] | {a['mean_of_seed_rates']:.2f} [{a['t_ci95'][0]:.2f}, "
                         f"{a['t_ci95'][1]:.2f}] | {row['cv2_between_seeds']:.2f} |")
        if s["comparisons"]:
            lines += ["", "Each learned arm / the PID, control-caused 250-frame rates (all seeds against all: the ratio of "
                      "mean per-seed rates, Welch t on the log scale, at Holm's level for its step; selected against "
                      "selected: cluster-robust Wald; paired: per evaluation seed, per hour):", "",
                      "| learned arm | RR [interval] (level) | p (Holm) | selected RR | paired difference | decision |",
                      "|---|---|---|---|---|---|"]
            for n, c in s["comparisons"].items():
                star = "**" if n == results["best"] else ""
                lines.append(f"| {star}{n}{star} | {c['ratio']:.2f} [{c['ci'][0]:.2f}, {c['ci'][1]:.2f}] "
                             f"({c['confidence']:.4f}) | {c['p']:.3g} ({c['p_holm']:.3g}) | {c['selected_ratio']:.2f} "
                             f"[{c['selected_ci'][0]:.2f}, {c['selected_ci'][1]:.2f}] | {c['paired_difference_per_h']:+.2f} "
                             f"[{c['paired_ci'][0]:+.2f}, {c['paired_ci'][1]:+.2f}] | {c['decision']} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m research.studies.benchmark2_evaluation", description=__doc__.split("\n\n")[0])
    p.add_argument("--arm", action="append", required=True, metavar="NAME=FOLDER",
                   help=f"an arm to evaluate: pid, or a learned arm ({', '.join(LEARNED_ARMS)}), and its folder")
    p.add_argument("--best", required=True, help="the best learned arm as named on validation before the evaluation")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--quick", action="store_true", help=f"toy sizes: {QUICK_TRIALS} trials x {QUICK_FRAMES} frames")
    argv = sys.argv[1:] if argv is None else list(argv)
    ns = p.parse_args(argv)
    try:
        pairs = [a.split("=", 1) for a in ns.arm]
        if any(len(x) != 2 or x[0] not in ("pid", *LEARNED_ARMS) for x in pairs):
            raise ArmError(f"--arm NAME=FOLDER, NAME one of pid, {', '.join(LEARNED_ARMS)}")
        arms = {name: load_arm(name, Path(folder)) for name, folder in pairs}
        for name, arm in arms.items():
            expected = PLAN_SEEDS["pid" if name == "pid" else "learned"]
            if not ns.quick and sorted(arm.seeds) != list(expected):
                raise ArmError(f"--arm {name}: seeds {sorted(arm.seeds)}, the plan's are {list(expected)}")
        named = best_on_validation(arms)
        if ns.best != named:
            raise ArmError(f"--best {ns.best}: the validation ranks {named} first (PLAN.md section 7)")
    except (ArmError, OSError, KeyError, ValueError) as exc:
        print(f"benchmark2_evaluation: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    trials, frames = (QUICK_TRIALS, QUICK_FRAMES) if ns.quick else (TRIALS, FRAMES)
    m = len(LEARNED_ARMS) * len(FAMILY)
    results = {"trials": trials, "frames": frames, "best": ns.best, "m": m,
               "arms": {n: {"seeds": a.seeds, "selected_seed": a.seeds[a.selected],
                            "controllers": [a.controller_key(i) for i in range(len(a.seeds))]} for n, a in arms.items()},
               "levels": {}}
    for level in LEVELS:
        records = {n: evaluate(a, level, ns.out, trials, frames) for n, a in arms.items()}
        selected = {n: evaluate(a, level, ns.out, trials, frames, selected=True) for n, a in arms.items()}
        results["levels"][level] = level_statistics(records, selected, level in FAMILY)
    cmd = "python -m research.studies.benchmark2_evaluation " + " ".join(argv)
    ns.out.mkdir(parents=True, exist_ok=True)
    (ns.out / "evaluation.json").write_text(json.dumps(results, indent=1))
    (ns.out / "report.md").write_text(report(results, cmd))
    print(f"benchmark2_evaluation: report {rel(ns.out / 'report.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "benchmark2_evaluation"))
