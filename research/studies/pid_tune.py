"""Equal tuning of the yaw / pitch PID (results/benchmark/PLAN.md section 7): random gains screened by
successive halving on the screening seeds with the DQN's frame budget, ranked by the validation objective that
picks DQN checkpoints (research.engine.plateau), the last rung's best 10 ranked on the validation set.

    .venv/bin/python -m research.studies.pid_tune --budget-from runs/plateau-screen/screen.json --out results/pid_tune
    .venv/bin/python -m research.studies.pid_tune --quick          # toy sizes, into runs/pid_tune-quick

Candidates: the configured gains (PidConfig), the previous grid search's best (research.gains.GRID_SEARCH_BEST),
then random ones: kp and kd log-uniform over [0.1x, 10x] of the configured gain, ki 0 with probability 1/3 and
otherwise uniform over [0, 10x], each of the six independently (seeded by --seed). Rung r (0, 1, 2) ranks the
candidates left on their first 2 x 3^r screening trials of TRIAL_FRAMES (3,000, 9,000, 27,000 frames each,
the earlier rungs' trials reused), trial j on seed 1000 + j at L0 (j even) or L6 (j odd), going on after a
loss as the validation trials do; the best third (eta = 3) goes on. The number of candidates is what the budget
buys after the final ranking's frames. All on the batched engine, every candidate's trials in one batch.
Writes OUT/search.json.gz (every candidate, its objective at each rung it ran, the final ranking), OUT/best.json
(the chosen gains as PidConfig fields) and OUT/report.md (both budgets, the ranks of the configured and the
previous gains).
"""
from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from research.engine import plateau
from research.engine.levels import BENCHMARK2_TRAINING_LEVELS, CONTROL_LEVELS, level_world
from research.engine.model_changes import KNOWN_CHANGES, changed_world
from research.engine.trials import batched_continuing_trials
from research.gains import GRID_SEARCH_BEST, pre_search_pid
from services.pid.core import TUNED_GAINS_FILE, PidConfig
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import replace
from services.runtime.provenance import record, relative, write_json_atomic, write_json_gz

ROOT = Path(__file__).resolve().parents[2]
SCREEN_SEED0 = 1000
TRIAL_FRAMES = 1500
"""Frames of one screening trial: rung r's 2 x 3^r trials give the plan's 3,000 / 9,000 / 27,000 frames."""
RUNGS = 3
ETA = 3
FINALISTS = 10
GAINS = tuple(f"{axis}_{g}" for axis in ("yaw", "pitch") for g in ("kp", "ki", "kd"))


@dataclass(frozen=True)
class Design:
    """Where a search screens and ranks: screening trial j runs at ``levels[j % len(levels)]`` on seed
    ``screen_seed0 + j``; the finalists are ranked by ``rank`` on ``validation_sets`` ((level, seeds) pairs)."""
    levels: tuple[str, ...]
    screen_seed0: int
    validation_sets: tuple[tuple[str, tuple[int, ...]], ...]
    rank: Callable = plateau.objective


def benchmark2_design(levels: tuple[str, ...]) -> Design:
    """results/benchmark2/PLAN.md's search on ``levels`` in turn: screening seeds 41,000 + j, the 100 validation
    trials of 9,000 frames (10 h) on seeds 40,800 + j at level j mod len(levels), the control-caused objective."""
    return Design(levels, 41_000, plateau.benchmark2_validation_sets(levels), plateau.control_objective)

DESIGNS = {
    "benchmark": Design(("L0", "L6"), SCREEN_SEED0, plateau.VALIDATION_SETS),
    "benchmark2-pilot": benchmark2_design(("L0", *CONTROL_LEVELS)),
    "benchmark2": benchmark2_design(BENCHMARK2_TRAINING_LEVELS),
}
"""benchmark: results/benchmark/PLAN.md section 7 (L0 and L6, the all-cause objective); benchmark2-pilot: its
section 10 (L0 and the candidates C1-C5); benchmark2: the PID arm's searches (L0 and C5+2)."""


def random_candidates(n: int, seed: int, base: PidConfig | None = None) -> list[dict]:
    """n random gain sets around ``base`` (None: the pre-search gains; the module docstring's distributions)."""
    base = base or pre_search_pid()
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        c = {}
        for name in GAINS:
            b = getattr(base, name)
            if name.endswith("_ki"):
                c[name] = 0.0 if rng.random() < 1 / 3 else float(rng.uniform(0.0, 10.0 * b))
            else:
                c[name] = float(b * 10.0 ** rng.uniform(-1.0, 1.0))
        out.append(c)
    return out


def rung_trials(rung: int) -> int:
    return 2 * ETA ** rung


def screen_frames(n0: int, trial_frames: int = TRIAL_FRAMES) -> int:
    """Frames the screen simulates for n0 candidates (each rung runs only its new trials)."""
    total, kept, done = 0, n0, 0
    for r in range(RUNGS):
        total += kept * (rung_trials(r) - done) * trial_frames
        done, kept = rung_trials(r), math.ceil(kept / ETA)
    return total


def candidates_for_budget(budget_frames: int, final_frames: int, trial_frames: int = TRIAL_FRAMES) -> int:
    """The most candidates whose screen fits the budget beside the final ranking's frames."""
    lo, hi = 0, max(0, (budget_frames - final_frames) // (rung_trials(0) * trial_frames))  # rung 0 alone bounds n
    while lo < hi:  # screen_frames grows with n: the largest n that fits
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if screen_frames(mid, trial_frames) + final_frames <= budget_frames else (lo, mid - 1)
    return int(lo)


def screening_trials(cands: list[dict], first: int, last: int, trial_frames: int,
                     model_change: str | None = None, design: Design = DESIGNS["benchmark"]) -> list[list[dict]]:
    """Trials first..last-1 of every candidate, per candidate a list of trial records (``model_change``: study 2's
    changed robot at every level)."""
    out: list[list[dict]] = [[] for _ in cands]
    for k, level in enumerate(design.levels):
        js = [j for j in range(first, last) if j % len(design.levels) == k]
        if not js:
            continue
        pids = [replace(PidConfig(), **c) for c in cands for _ in js]
        seeds = [design.screen_seed0 + j for _ in cands for j in js]
        records = batched_continuing_trials(None, 20, seeds, trial_frames, mode="pid_only",
                                            world=changed_world(level_world(level), model_change), pid=pids, chunk=4096)
        for k in range(len(cands)):
            out[k] += records[k * len(js):(k + 1) * len(js)]
    return out


def search(n0: int, seed: int, trial_frames: int, final_frames_per_trial: int, model_change: str | None = None,
           design: Design = DESIGNS["benchmark"]) -> dict:
    base = pre_search_pid()
    configured = {g: getattr(base, g) for g in GAINS}
    cands = [{"name": "configured", "gains": configured},
             {"name": "previous search", "gains": {**configured, **GRID_SEARCH_BEST}}]
    cands += [{"name": f"random {i}", "gains": g} for i, g in enumerate(random_candidates(max(0, n0 - len(cands)), seed))]
    for c in cands:
        c["records"], c["rungs"] = [], []
    alive, done, frames, t0 = list(range(len(cands))), 0, 0, time.perf_counter()
    for r in range(RUNGS):
        need = rung_trials(r)
        new = screening_trials([cands[i]["gains"] for i in alive], done, need, trial_frames, model_change, design)
        for i, recs in zip(alive, new):
            cands[i]["records"] += recs
            cands[i]["rungs"].append(list(design.rank(cands[i]["records"])))
        frames += len(alive) * (need - done) * trial_frames
        done = need
        alive.sort(key=lambda i: tuple(cands[i]["rungs"][-1]))
        if r < RUNGS - 1:
            alive = alive[:math.ceil(len(alive) / ETA)]
    finalists = alive[:FINALISTS]
    finals = plateau.validate_pids([replace(PidConfig(), **cands[i]["gains"]) for i in finalists], final_frames_per_trial,
                                   model_change, design.validation_sets, design.rank)
    for i, v in zip(finalists, finals):
        cands[i]["validation"] = v
    ranking = sorted(finalists, key=lambda i: tuple(cands[i]["validation"]["objective"]))
    screen_rank = {i: k + 1 for k, i in enumerate(alive)}
    for c in cands:
        c.pop("records")
    return {"candidates": cands, "finalists": finalists, "ranking": ranking, "best": cands[ranking[0]],
            "screen_frames": frames, "final_frames": sum(v["validation_frames"] for v in finals),
            "wall_s": time.perf_counter() - t0, "last_rung_rank": screen_rank}


def report_text(result: dict, budget: int, budget_source: str, cmd: str, model_change: str | None = None) -> str:
    cands = result["candidates"]
    used = result["screen_frames"] + result["final_frames"]

    def rung_reached(c):
        return len(c["rungs"])

    lines = ["# Equal tuning of the yaw / pitch PID (results/benchmark/PLAN.md section 7)", "", f"- command: `{cmd}`",
             f"- budget B_PID = B_DQN = {budget:,} frames ({budget_source}); used {used:,} (screen "
             f"{result['screen_frames']:,}, final ranking {result['final_frames']:,}), {result['wall_s']:.0f} s wall",
             f"- {len(cands)} candidates, successive halving (eta {ETA}, {RUNGS} rungs of {rung_trials(0)}, "
             f"{rung_trials(1)}, {rung_trials(2)} screening trials), the last rung's best {FINALISTS} on the "
             "validation set",
             f"- robot: {model_change} ({KNOWN_CHANGES[model_change]}) at every level of every trial" if model_change
             else "- robot: nominal", "",
             "| final rank | candidate | " + " | ".join(GAINS) + " | validation objective |",
             "|---|---|" + "---|" * len(GAINS) + "---|"]
    for k, i in enumerate(result["ranking"], 1):
        c = cands[i]
        o = c["validation"]["objective"]
        lines.append(f"| {k} | {c['name']} | " + " | ".join(f"{c['gains'][g]:.3g}" for g in GAINS)
                     + f" | {o[0]}, {o[1]}, {o[2]}, {o[3]:.4f} |")
    lines.append("")
    for c in cands[:2]:
        where = (f"final rank {result['ranking'].index(cands.index(c)) + 1}" if "validation" in c else
                 f"dropped at rung {rung_reached(c) - 1}" if rung_reached(c) < RUNGS else
                 f"rank {result['last_rung_rank'][cands.index(c)]} of the last rung, not a finalist")
        lines.append(f"- {c['name']} gains: {where}; objective at each rung it ran: {c['rungs']}")
    best = result["best"]
    lines += ["", f"**Chosen: {best['name']}** (" + ", ".join(f"{g} {best['gains'][g]:.3g}" for g in GAINS) + ").", ""]
    return "\n".join(lines)


def install_gains(best: dict, command: str, search: Path, seed: int, target: Path = TUNED_GAINS_FILE,
                  screen_seed0: int = SCREEN_SEED0) -> Path:
    """Writes ``best``'s gains as the PID's defaults, with ``command`` and the sha256 of the search they were
    chosen from (services.runtime.provenance)."""
    prov = record(command, [search], seeds={"candidates": seed, "screen_seed0": screen_seed0}, root=ROOT)
    return write_json_atomic(target, {"gains": best["gains"], "chosen": best["name"], "provenance": prov})


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m research.studies.pid_tune", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=None, help="default runs/pid_tune (with --quick runs/pid_tune-quick)")
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--budget-frames", type=int, help="B_PID in simulated frames")
    budget.add_argument("--budget-from", type=Path, help="a plateau_screen.json (or several runs' screen.json): "
                                                         "B_PID = the frames its runs simulated")
    p.add_argument("--seed", type=int, default=0, help="seed of the random candidates")
    p.add_argument("--quick", action="store_true", help="toy sizes: 9 candidates, 300-frame trials")
    p.add_argument("--install", action="store_true",
                   help=f"also install the chosen gains as the PID's defaults ({relative(TUNED_GAINS_FILE)}, whole or not at "
                        "all, with this command and the sha256 of OUT/search.json.gz as its provenance)")
    p.add_argument("--design", choices=tuple(DESIGNS), default="benchmark",
                   help="where the search screens and ranks: benchmark (results/benchmark/PLAN.md section 7), "
                        "benchmark2-pilot (results/benchmark2/PLAN.md section 10: L0 and C1-C5, control-caused losses) "
                        "or benchmark2 (its PID arm: L0 and the qualifying C5+2)")
    p.add_argument("--model-change", choices=tuple(KNOWN_CHANGES), default=None,
                   help="search on study 2's changed robot (results/study2/PLAN.md: the re-tuned PID reference)")
    ns = p.parse_args(argv)
    if ns.quick:
        trial_frames, final_frames, budget, source = 300, 300, None, "--quick"
    else:
        trial_frames, final_frames = TRIAL_FRAMES, plateau.VALIDATION_FRAMES
        if ns.budget_frames is not None:
            budget, source = ns.budget_frames, "--budget-frames"
        elif ns.budget_from is not None:
            try:
                runs = json.loads(ns.budget_from.read_text())["runs"]
                budget, source = int(sum(r["frames_simulated"] for r in runs)), f"the frames of {ns.budget_from}'s runs"
            except (OSError, ValueError, KeyError, TypeError) as exc:
                print(f"pid_tune: cannot read a budget from {ns.budget_from}: {exc}", file=sys.stderr)
                return 2
        else:
            print("pid_tune: give --budget-frames or --budget-from (the plan ties B_PID to B_DQN)", file=sys.stderr)
            return 2
    design = DESIGNS[ns.design]
    final_total = FINALISTS * sum(len(s) for _, s in design.validation_sets) * final_frames
    n0 = 9 if ns.quick else candidates_for_budget(budget, final_total, trial_frames)
    if n0 < FINALISTS and not ns.quick:
        print(f"pid_tune: a budget of {budget:,} frames buys {n0} candidates, fewer than the {FINALISTS} finalists",
              file=sys.stderr)
        return 2
    out = ns.out or ROOT / "runs" / ("pid_tune-quick" if ns.quick else "pid_tune")
    result = search(n0, ns.seed, trial_frames, final_frames, ns.model_change, design)
    if ns.quick:  # no budget to match: report what was used
        budget = result["screen_frames"] + result["final_frames"]
    out.mkdir(parents=True, exist_ok=True)
    write_json_gz(out / "search.json.gz", {"budget_frames": budget, "budget_source": source, "model_change": ns.model_change,
                                           "design": ns.design, **{k: v for k, v in result.items() if k != "last_rung_rank"}})
    (out / "best.json").write_text(json.dumps(result["best"]["gains"], indent=2) + "\n")
    cmd = "python -m research.studies.pid_tune " + " ".join(sys.argv[1:] if argv is None else argv)
    (out / "report.md").write_text(report_text(result, budget, source, cmd, ns.model_change))
    if ns.install:
        install_gains(result["best"], cmd, out / "search.json.gz", ns.seed, screen_seed0=design.screen_seed0)
    print(f"pid_tune: chosen {result['best']['name']}: {json.dumps(result['best']['gains'])}; report {out / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "pid_tune"))
