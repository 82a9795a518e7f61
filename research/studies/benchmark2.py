"""Benchmark 2's runs (results/benchmark2/PLAN.md). ``pilot``: section 10's step 2, the pilot PID at L0 and
every candidate level C1-C5, 20 trials x 45,000 frames each on the pilot seeds (40,900 + j), on the batched
engine, every trial going on after a loss; per level the 250-frame loss-event rates, all-cause and
control-caused (section 3), with exact Poisson intervals, and whether the level qualifies (section 4:
control-caused at least 6 per hour). Output under runs/benchmark2 unless --out says otherwise.

    .venv/bin/python -m research.studies.benchmark2 pilot --pid-gains results/benchmark2/pilot/pid_tune/best.json \\
        --out results/benchmark2/pilot
    .venv/bin/python -m research.studies.benchmark2 pilot --quick        # CI: 2 levels, 2 short trials, runs/

Writes OUT/pilot.json (every trial's record and the per-level figures) and OUT/report.md; a later run with the
same gains and sizes reuses OUT/pilot.json's trials (resumable).

``paper-dqn``: section 6's arm 2, the paper-faithful DQN, one training to plateau per training seed (PAPER_ARM,
the dated section of PLAN.md that fixes it), each under OUT/seed<S>; resumable seed by seed and stage by stage
(an interrupted stage 3 starts again from stage2.pt). Writes OUT/arm.json and OUT/report.md.

    .venv/bin/python -m research.studies.benchmark2 paper-dqn --out results/benchmark2/dqn-paper --workers 2

``best-shot-screen``: section 6's arm 3 screen, the configurations of SCREEN (one seed, 1 M frames each with a
2-hour validation) under OUT/<configuration>, resumable configuration by configuration; writes OUT/screen.json
and OUT/report.md with the choice once every configuration has run.

    .venv/bin/python -m research.studies.benchmark2 best-shot-screen --out results/benchmark2/best-shot-screen \\
        --workers 2

``best-shot``: section 6's arm 3, the screen's choice (BEST_SHOT) on seeds 10-19 as arm 2 runs, on
BEST_SHOT_BUDGET frames per seed; resumable seed by seed as arm 2.

    .venv/bin/python -m research.studies.benchmark2 best-shot --out results/benchmark2/dqn-best-shot --workers 2
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

from research import loss_events as le
from research.dqn.vector_train import TrainerConfig, train, validation_frames
from research.engine.levels import (
    BENCHMARK2_TRAINING_LEVELS,
    CONTROL_LEVEL_NAMES,
    CONTROL_LEVELS,
    RAISE_STEPS,
    control_levels,
    level_world,
)
from research.engine.trials import batched_continuing_trials
from research.ppo.train import PpoConfig
from research.ppo.train import train as ppo_train
from research.studies.pid_tune import GAINS
from services.pid.core import TUNED_GAINS_FILE, PidConfig, gains_of
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import replace
from services.runtime.modelfile import sha256_of
from services.runtime.provenance import relative

ROOT = Path(__file__).resolve().parents[2]
PILOT_SEED0 = 40_900
"""PLAN.md section 9: the pilot's seeds, 40,900 + j (s mod 1000 = 900-999)."""
PILOT_TRIALS, PILOT_FRAMES = 20, 45_000
"""PLAN.md section 4: 20 trials x 45,000 frames = 10 h per level."""
QUALIFYING_RATE = 6.0
"""PLAN.md section 4: a level qualifies at 6 or more control-caused 250-frame loss events per hour."""
PILOT_LEVELS = ("L0", *CONTROL_LEVELS)
PRIMARY = "250"
ARM_BUDGET_FRAMES = 80_000_000
"""PLAN.md section 6: B, every arm's frames of training, tuning, screening and validation together."""
ARM_SEEDS = tuple(range(10, 20))
"""PLAN.md's dated section on the DQN arms: each learned arm's 10 training seeds."""
PAPER_ARM = TrainerConfig(history=20, stage1_frames=20_000, pretrain_steps=20_000, stage2_frames=60_000,
                          stage3_frames=ARM_BUDGET_FRAMES // len(ARM_SEEDS), stage3_block_frames=1_000_000, patience=3,
                          validation="benchmark2", budget_frames=ARM_BUDGET_FRAMES // len(ARM_SEEDS),
                          levels=BENCHMARK2_TRAINING_LEVELS)
"""PLAN.md section 6's arm 2 as its dated section fixes it: the first benchmark's curriculum and DQN (gamma 0.95,
replay 2,000, the pre-search PID as the teacher, 8 stacks) on L0 and C5+2 in turn, stage 3 in blocks of 1 M
frames, each checkpoint validated on the 100 x 9,000-frame set (control-caused objective), patience 3, B / 10 =
8 M frames per seed, validation included."""
QUICK_ARM = replace(PAPER_ARM, envs=2, stage1_frames=200, pretrain_steps=20, stage2_frames=400, stage3_frames=2_000,
                    stage3_block_frames=400, plateau_validation_frames=20, budget_frames=6_000)
"""--quick: the arm's procedure at toy sizes (two blocks), to check a setup; its figures mean nothing."""
PPO_ARM = PpoConfig(kind="direct", seed=10, levels=BENCHMARK2_TRAINING_LEVELS, validation="benchmark2",
                    budget_frames=ARM_BUDGET_FRAMES // len(ARM_SEEDS), patience=3)
"""PLAN.md section 6's arm 5 as its dated section fixes it: SB3's PPO with continuous yaw and pitch rates, 64 envs
at L0 and C5+2 in turn, a checkpoint about every 1 M frames validated on the 100 x 9,000-frame set, patience 3,
B / 10 = 8 M frames per seed, validation included."""
RESIDUAL_ARM = replace(PPO_ARM, kind="residual", bound=0.25)
"""PLAN.md section 6's arm 4: PPO_ARM learning a correction of at most 0.25 of the rate limit to the installed
tuned PID's rates."""
QUICK_PPO_ARM = replace(PPO_ARM, envs=4, n_steps=32, batch_size=64, n_epochs=2, block_rollouts=2,
                        validation_frames=20, budget_frames=5_000)
"""--quick: the arm's procedure at toy sizes (two blocks), to check a setup; its figures mean nothing."""
QUICK_RESIDUAL_ARM = replace(QUICK_PPO_ARM, kind="residual", bound=0.25)

SCREEN_SEED = 20
"""PLAN.md's dated section on the DQN arms: seeds 20-29 are for screens; the best-shot screen's one seed."""
SCREEN_FRAMES = 1_000_000
"""PLAN.md section 6, arm 3: each screened configuration's frames, training and its 2-hour validation together."""
SCREEN_BASE = replace(PAPER_ARM, seed=SCREEN_SEED, stage3_frames=740_000, stage3_block_frames=740_000,
                      validation="benchmark2-screen", budget_frames=SCREEN_FRAMES)
"""A screened configuration's run: PAPER_ARM's curriculum, one stage-3 block of 740,000 frames, then the
20 x 9,000-frame validation (20,000 + 60,000 + 740,000 + 180,000 = SCREEN_FRAMES)."""
EXPERT = {"teacher": "installed", "gamma": 0.98, "n_step": 3, "replay_size": 100_000, "dueling": True,
          "polyak_window_updates": 50_000}
"""The screen's expert configuration (PLAN.md's dated section before the screen): the tuned PID as the teacher,
gamma 0.98, 3-step returns, a replay of 10^5, dueling heads, checkpoints acting with a Polyak average over
50,000 steps; one update per frame."""
SCREEN = {
    "paper": {},
    "expert": EXPERT,
    "expert-gamma0.99": {**EXPERT, "gamma": 0.99},
    "expert-replay1e6": {**EXPERT, "replay_size": 1_000_000},
    "expert-1step": {**EXPERT, "n_step": 1},
    "expert-no-dueling": {**EXPERT, "dueling": False},
    "expert-no-average": {**EXPERT, "polyak_window_updates": 0},
    "expert-utd0.25": {**EXPERT, "train_every": 4},
}
"""The best-shot screen's 8 configurations (changes to SCREEN_BASE), in the order that breaks ties; "paper" is
the reference and cannot be chosen (arm 2 is the paper's)."""
QUICK_SCREEN_BASE = replace(QUICK_ARM, seed=SCREEN_SEED, stage3_frames=400, stage3_block_frames=400,
                            validation="benchmark2-screen", budget_frames=6_000)
"""--quick: the screen's procedure at toy sizes, to check a setup; its figures mean nothing."""


BEST_SHOT: str | None = None
"""Arm 3's configuration: the screen's choice (screen_choice on OUT/screen.json of ``best-shot-screen``), written
here once the screen has run, with the dated note in PLAN.md that names it; None until then, and ``best-shot``
refuses to run. tests/research/studies/test_benchmark2.py holds it equal to the committed screen's choice."""
BEST_SHOT_BUDGET = (ARM_BUDGET_FRAMES - len(SCREEN) * SCREEN_FRAMES) // len(ARM_SEEDS)
"""PLAN.md's dated section on arm 3: (B - the screen's 8,000,000) / 10 = 7,200,000 frames per seed, validation
included."""


def best_shot_arm(choice: str) -> TrainerConfig:
    """Arm 3 with the screened configuration ``choice``: PAPER_ARM's procedure (seeds 10-19, blocks of 1 M frames,
    the 10-hour validation, patience 3) with its changes, on BEST_SHOT_BUDGET frames per seed."""
    if choice not in SCREEN or choice == "paper":
        raise ValueError(f"arm 3 takes a screened configuration but the reference: {', '.join(list(SCREEN)[1:])}")
    return replace(PAPER_ARM, **SCREEN[choice], stage3_frames=BEST_SHOT_BUDGET, budget_frames=BEST_SHOT_BUDGET)


def screen_choice(rows: list[dict]) -> str:
    """The best-shot arm's configuration: the lowest validation objective among the screened ones but "paper",
    ties to the earlier in SCREEN's order."""
    order = list(SCREEN)
    candidates = [r for r in rows if r["config"] != "paper"]
    return min(candidates, key=lambda r: (tuple(r["best_objective"]), order.index(r["config"])))["config"]


def level_figures(records: list[dict]) -> dict:
    """A level's 250-frame figures: events all-cause and by cause, exposure, rates with exact intervals."""
    hours = sum(r["loss_events"][PRIMARY]["exposure_frames"] for r in records) / le.FRAMES_PER_HOUR
    events = sum(r["loss_events"][PRIMARY]["events"] for r in records)
    control = sum(r["loss_causes"][PRIMARY]["control"] for r in records)
    rate_all, rate_control = le.poisson_rate(events, hours), le.poisson_rate(control, hours)
    return {"trials": len(records), "exposure_hours": hours, "events": events, "control": control,
            "perception": events - control, "rate": rate_all.rate, "rate_ci": list(rate_all.ci),
            "control_rate": rate_control.rate, "control_rate_ci": list(rate_control.ci),
            "qualifies": rate_control.rate >= QUALIFYING_RATE,  # L0 is the reference, not a candidate
            "events_20": sum(r["loss_events"]["20"]["events"] for r in records),
            "control_20": sum(r["loss_causes"]["20"]["control"] for r in records)}


def run_pilot(gains: dict, levels, trials: int, frames: int) -> dict[str, list[dict]]:
    """Each level's trials side by side in one batch: trial j of a level on seed PILOT_SEED0 + j, the same
    seeds at every level (common random numbers)."""
    pid = replace(PidConfig(), **gains)
    seeds = [PILOT_SEED0 + j for j in range(trials)]
    return {lv: batched_continuing_trials(None, 20, seeds, frames, mode="pid_only", world=level_world(lv), pid=pid)
            for lv in levels}


def report_text(figures: dict, key: dict, cmd: str, wall_s: float) -> str:
    lines = ["# Benchmark 2: the pilot (results/benchmark2/PLAN.md section 10)", "", f"- command: `{cmd}`",
             f"- the pilot PID: {key['gains_file']} (sha256 {key['gains_sha256'][:12]}...): "
             + ", ".join(f"{k} {v:.3g}" for k, v in key["gains"].items()),
             f"- {key['trials']} trials x {key['frames']:,} frames per level, seeds {PILOT_SEED0}-"
             f"{PILOT_SEED0 + key['trials'] - 1}, batched engine, trials going on after every loss; {wall_s:.0f} s wall",
             f"- a level qualifies at >= {QUALIFYING_RATE:g} control-caused 250-frame loss events per hour (section 4)",
             "", "| level | what | exposure [h] | 250-frame events (control / perception) | all-cause rate [1/h] "
             "[95% exact] | control-caused rate [1/h] [95% exact] | 20-frame events (control) | qualifies |",
             "|---|---|---|---|---|---|---|---|"]
    for lv, f in figures.items():
        base, _, step = lv.partition("+")
        what = CONTROL_LEVEL_NAMES.get(base, "nominal") + (f", raised {step} step(s)" if step else "")
        lines.append(f"| {lv} | {what} | {f['exposure_hours']:.2f} | {f['events']} ({f['control']} / {f['perception']}) "
                     f"| {f['rate']:.2f} [{f['rate_ci'][0]:.2f}, {f['rate_ci'][1]:.2f}] | {f['control_rate']:.2f} "
                     f"[{f['control_rate_ci'][0]:.2f}, {f['control_rate_ci'][1]:.2f}] | {f['events_20']} "
                     f"({f['control_20']}) | {'(reference)' if lv == 'L0' else 'yes' if f['qualifies'] else 'no'} |")
    qualified = [lv for lv, f in figures.items() if f["qualifies"] and lv != "L0"]
    lines += ["", f"Qualifying levels: {', '.join(qualified)}." if qualified else
              "No candidate level qualifies: PLAN.md section 4's raising rule applies.", ""]
    return "\n".join(lines)


def pilot(ns) -> int:
    if ns.quick:
        levels, trials, frames, out = ("L0", "C5"), 2, 2_000, ns.out or ROOT / "runs" / "benchmark2-quick"
    else:
        levels, trials, frames, out = PILOT_LEVELS, PILOT_TRIALS, PILOT_FRAMES, ns.out or ROOT / "runs" / "benchmark2"
    if ns.raise_step:  # PLAN.md section 4's raising rule: the pilot at the raised candidates only
        raised = tuple(control_levels(ns.raise_step))
        levels = raised[:1] if ns.quick else raised
    if ns.pid_gains is None:
        gains = {g: getattr(PidConfig(), g) for g in GAINS}
        gains_file, gains_sha = f"the configured gains ({relative(TUNED_GAINS_FILE)})", sha256_of(TUNED_GAINS_FILE)
    else:
        try:
            gains, gains_sha = gains_of(json.loads(ns.pid_gains.read_text())), sha256_of(ns.pid_gains)
            replace(PidConfig(), **gains)
        except (OSError, ValueError, TypeError, KeyError) as exc:
            print(f"benchmark2: cannot read PID gains from {ns.pid_gains}: {exc}", file=sys.stderr)
            return 2
        gains_file = str(ns.pid_gains)
    key = {"gains": gains, "gains_file": gains_file, "gains_sha256": gains_sha, "levels": list(levels),
           "trials": trials, "frames": frames}
    path = out / "pilot.json"
    t0 = time.perf_counter()
    saved = json.loads(path.read_text()) if path.is_file() else None
    if saved is not None and saved.get("key") == key:
        by_level, wall = saved["trials"], saved["wall_s"]
    else:
        by_level = run_pilot(gains, levels, trials, frames)
        wall = time.perf_counter() - t0
    figures = {lv: level_figures(recs) for lv, recs in by_level.items()}
    out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": key, "figures": figures, "wall_s": wall, "trials": by_level}, indent=1))
    cmd = "python -m research.studies.benchmark2 " + " ".join(ns.argv)
    (out / "report.md").write_text(report_text(figures, key, cmd, wall))
    print(json.dumps({"out": str(out), **{lv: [f["control_rate"], f["qualifies"]] for lv, f in figures.items()}}))
    return 0


def train_seed(job: tuple[TrainerConfig, str]) -> dict:
    """One seed of a DQN arm (a worker process): its plateau run's best checkpoint, objective and costs."""
    cfg, out = job
    t0, cpu0 = time.perf_counter(), time.process_time()
    report = train(cfg, Path(out))
    s3 = report["stage3"]
    frames = sum(report[f"stage{k}"]["frames"] for k in (1, 2)) + s3["frames"] + s3["validation_frames"]
    return {"seed": cfg.seed, "out": out, "best_checkpoint": s3["best_checkpoint"], "best_objective": s3["best_objective"],
            "stopped": s3["stopped"], "curve": [[b["frames"], b["objective"]] for b in s3["blocks"]],
            "frames_simulated": frames, "wall_s_this_run": round(time.perf_counter() - t0, 1),
            "cpu_s_this_run": round(time.process_time() - cpu0, 1)}


def ppo_seed(job: tuple[PpoConfig, str]) -> dict:
    """One seed of a rate-policy arm (a worker process): train_seed's record for research.ppo.train."""
    cfg, out = job
    t0, cpu0 = time.perf_counter(), time.process_time()
    report = ppo_train(cfg, Path(out))
    return {"seed": cfg.seed, "out": out, "best_checkpoint": report["best_policy"],
            "best_objective": report["best_objective"], "stopped": report["stopped"],
            "curve": [[b["frames"], b["objective"]] for b in report["blocks"]],
            "frames_simulated": report["frames_simulated"], "wall_s_this_run": round(time.perf_counter() - t0, 1),
            "cpu_s_this_run": round(time.process_time() - cpu0, 1)}


def arm_report(title: str, runs: list[dict], cfg, trial_frames: int, cmd: str) -> str:
    settings = json.dumps({k: v for k, v in dataclasses.asdict(cfg).items() if k != "seed"})
    lines = [f"# Benchmark 2, {title}", "", f"- command: `{cmd}`",
             f"- per seed (its seed the row's): `{settings}`",
             "- objective (lower is better, in this order): control-caused 250-, 100-, 20-frame loss events in the "
             f"100 validation trials of {trial_frames:,} frames (L0 and C5+2), then minus the mean "
             "immediate reward", "",
             "| seed | stopped | best checkpoint | objective | validation curve (training frames: control-caused "
             "250-frame events) | frames simulated |",
             "|---|---|---|---|---|---|"]
    for r in runs:
        o = r["best_objective"]
        curve = ", ".join(f"{f:,}: {obj[0]}" for f, obj in r["curve"])
        lines.append(f"| {r['seed']} | {r['stopped']} | {r['best_checkpoint']} | {o[0]}, {o[1]}, {o[2]}, {o[3]:.4f} | "
                     f"{curve} | {r['frames_simulated']:,} |")
    total = sum(r["frames_simulated"] for r in runs)
    cpu = sum(r["cpu_s_this_run"] for r in runs)
    per_seed = [r["best_objective"][0] for r in runs]
    lines += ["", f"Frames simulated by the arm: {total:,} of B = {ARM_BUDGET_FRAMES:,}. Mean per-seed validation "
              f"objective (control-caused 250-frame events in 10 h): {sum(per_seed) / len(per_seed):.2f} over "
              f"{len(runs)} seeds. CPU time of this invocation's training (seeds trained before it not counted): "
              f"{cpu:,.0f} s.", ""]
    return "\n".join(lines)


def run_arm(ns, base, name: str, worker, title: str, trial_frames: int) -> int:
    """Every seed of ``ns.seeds`` through ``worker`` (ns.workers side by side), each under OUT/seed<S>; then
    OUT/arm.json (the seeds run before, by other invocations, kept) and OUT/report.md."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    out = ns.out or ROOT / "runs" / (f"benchmark2-{name}-quick" if ns.quick else f"benchmark2-{name}")
    jobs = [(replace(base, seed=s), str(out / f"seed{s}")) for s in ns.seeds]
    runs = []
    with ProcessPoolExecutor(ns.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        for run in pool.map(worker, jobs):
            runs.append(run)
            print(json.dumps({k: run[k] for k in ("seed", "best_checkpoint", "best_objective", "stopped")}), flush=True)
    out.mkdir(parents=True, exist_ok=True)
    earlier = json.loads((out / "arm.json").read_text())["runs"] if (out / "arm.json").is_file() else []
    runs = sorted({**{r["seed"]: r for r in earlier}, **{r["seed"]: r for r in runs}}.values(), key=lambda r: r["seed"])
    (out / "arm.json").write_text(json.dumps({"config": dataclasses.asdict(base), "runs": runs}, indent=1))
    cmd = "python -m research.studies.benchmark2 " + " ".join(ns.argv)
    (out / "report.md").write_text(arm_report(title, runs, base, trial_frames, cmd))
    print(f"benchmark2: {len(runs)} seeds; report {out / 'report.md'}")
    return 0


def paper_dqn(ns) -> int:
    base = QUICK_ARM if ns.quick else PAPER_ARM
    return run_arm(ns, base, "dqn-paper", train_seed, "the paper-faithful DQN arm (PLAN.md section 6, arm 2)",
                   base.plateau_validation_frames)


def best_shot(ns) -> int:
    choice = ns.config or BEST_SHOT
    if choice is None:
        print("benchmark2: best-shot has no configuration yet: run best-shot-screen, then write its choice into "
              "research/studies/benchmark2.py BEST_SHOT (or name one with --config)", file=sys.stderr)
        return 2
    base = replace(QUICK_ARM, **SCREEN[choice]) if ns.quick else best_shot_arm(choice)
    return run_arm(ns, base, "dqn-best-shot", train_seed, f"the best-shot DQN arm, configuration {choice} (PLAN.md "
                   "section 6, arm 3)", base.plateau_validation_frames)


def rate_arm(ns) -> int:
    arm = {"ppo": (QUICK_PPO_ARM, PPO_ARM, "PPO with continuous rate actions (PLAN.md section 6, arm 5)"),
           "residual": (QUICK_RESIDUAL_ARM, RESIDUAL_ARM, "the residual on the PID (PLAN.md section 6, arm 4)")}
    quick, full, title = arm[ns.command]
    base = quick if ns.quick else full
    return run_arm(ns, base, ns.command, ppo_seed, title, base.validation_frames)


def best_shot_screen(ns) -> int:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    base = QUICK_SCREEN_BASE if ns.quick else SCREEN_BASE
    out = ns.out or ROOT / "runs" / ("benchmark2-screen-quick" if ns.quick else "benchmark2-screen")
    names = ns.configs or list(SCREEN)
    jobs = [(replace(base, **SCREEN[name]), str(out / name)) for name in names]
    rows = []
    with ProcessPoolExecutor(ns.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        for name, run in zip(names, pool.map(train_seed, jobs)):
            report = json.loads((Path(run["out"]) / "train.json").read_text())
            rows.append({"config": name, "changes": SCREEN[name], **run,
                         "stage3_frames_per_s": report["stage3"]["blocks"][0]["frames_per_s"]})
            print(json.dumps({k: rows[-1][k] for k in ("config", "best_objective", "frames_simulated")}), flush=True)
    out.mkdir(parents=True, exist_ok=True)
    complete = set(names) == set(SCREEN)
    choice = screen_choice(rows) if complete else None
    (out / "screen.json").write_text(json.dumps({"base": dataclasses.asdict(base), "rows": rows, "choice": choice},
                                                indent=1))
    cmd = "python -m research.studies.benchmark2 " + " ".join(ns.argv)
    (out / "report.md").write_text(screen_report(rows, base, choice, cmd))
    print(f"benchmark2: screened {len(rows)} configurations; choice {choice}; report {out / 'report.md'}")
    return 0


def screen_report(rows: list[dict], base: TrainerConfig, choice: str | None, cmd: str) -> str:
    lines = ["# Benchmark 2, the best-shot DQN's screen (PLAN.md section 6, arm 3)", "", f"- command: `{cmd}`",
             f"- each configuration: seed {base.seed}, {base.budget_frames:,} frames (stages 1-2 "
             f"{base.stage1_frames + base.stage2_frames:,}, stage 3 {base.stage3_frames:,}, validation "
             f"{validation_frames(base):,}); the rest as arm 2 (PAPER_ARM)",
             "- objective (lower is better, in this order): control-caused 250-, 100-, 20-frame loss events in the "
             f"validation's 20 trials of {base.plateau_validation_frames:,} frames (L0 and C5+2), then minus the "
             "mean immediate reward; one seed each, so a difference of a few events is within the noise", "",
             "| configuration | changes to the paper arm | objective | L0 | C5+2 | stage-3 frames/s | CPU s |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        o = r["best_objective"]
        train_json = json.loads((Path(r["out"]) / "train.json").read_text())
        per_level = train_json["stage3"]["blocks"][0]["per_level"]
        changes = ", ".join(f"{k} {v}" for k, v in r["changes"].items()) or "(none: the reference)"
        lines.append(f"| {r['config']} | {changes} | {o[0]}, {o[1]}, {o[2]}, {o[3]:.4f} | "
                     f"{per_level['L0'][0]} | {per_level[BENCHMARK2_TRAINING_LEVELS[1]][0]} | "
                     f"{r['stage3_frames_per_s']:,.0f} | {r['cpu_s_this_run']:,.0f} |")
    total = sum(r["frames_simulated"] for r in rows)
    lines += ["", f"Frames simulated by the screen: {total:,} (of the arm's B = {ARM_BUDGET_FRAMES:,}).", "",
              f"**Choice** (the lowest objective but the reference, ties to the earlier): {choice}" if choice else
              "**No choice**: the screen has not run every configuration.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m research.studies.benchmark2", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    q = sub.add_parser("pilot", help="PLAN.md section 10 step 2: the pilot PID at L0 and C1-C5")
    q.add_argument("--pid-gains", type=Path, default=None,
                   help="the pilot search's gains (a JSON of PidConfig gain fields, or an installed gains file); "
                        "default: the configured gains")
    q.add_argument("--out", type=Path, default=None, help="default runs/benchmark2 (with --quick runs/benchmark2-quick)")
    q.add_argument("--quick", action="store_true", help="toy sizes: L0 and C5, 2 trials x 2,000 frames")
    q.add_argument("--raise-step", type=int, choices=range(1, RAISE_STEPS + 1), default=0,
                   help="PLAN.md section 4's raising rule: the candidates raised this many steps (C1+K ... C5+K)")
    d = sub.add_parser("paper-dqn", help="PLAN.md section 6 arm 2: the paper-faithful DQN, one plateau run per seed")
    d.add_argument("--seeds", type=int, nargs="+", default=list(ARM_SEEDS), help="training seeds (default 10-19)")
    d.add_argument("--workers", type=int, default=1, help="seeds trained side by side (one core each)")
    d.add_argument("--out", type=Path, default=None,
                   help="default runs/benchmark2-dqn-paper (with --quick runs/benchmark2-dqn-quick)")
    d.add_argument("--quick", action="store_true", help="toy sizes (QUICK_ARM): checks the setup in a minute")
    b = sub.add_parser("best-shot-screen", help="PLAN.md section 6 arm 3's screen: 8 configurations x 1 seed x 1 M "
                                                "frames, each validated on 2 hours")
    b.add_argument("--configs", nargs="+", choices=list(SCREEN), default=None,
                   help="screen only these (default all; a choice is made only when all have run)")
    b.add_argument("--workers", type=int, default=1, help="configurations trained side by side (one core each)")
    b.add_argument("--out", type=Path, default=None,
                   help="default runs/benchmark2-screen (with --quick runs/benchmark2-screen-quick)")
    b.add_argument("--quick", action="store_true", help="toy sizes (QUICK_SCREEN_BASE): checks the setup in a minute")
    a = sub.add_parser("best-shot", help="PLAN.md section 6 arm 3: the screen's choice (BEST_SHOT), one plateau run "
                                         "per seed")
    a.add_argument("--config", choices=list(SCREEN)[1:], default=None,
                   help=f"a screened configuration (default BEST_SHOT, the screen's choice: {BEST_SHOT})")
    a.add_argument("--seeds", type=int, nargs="+", default=list(ARM_SEEDS), help="training seeds (default 10-19)")
    a.add_argument("--workers", type=int, default=1, help="seeds trained side by side (one core each)")
    a.add_argument("--out", type=Path, default=None,
                   help="default runs/benchmark2-dqn-best-shot (with --quick runs/benchmark2-dqn-best-shot-quick)")
    a.add_argument("--quick", action="store_true", help="toy sizes (QUICK_ARM with the configuration's changes)")
    for name, arm in (("residual", "4, the residual on the tuned PID"), ("ppo", "5, PPO with continuous rates")):
        r = sub.add_parser(name, help=f"PLAN.md section 6 arm {arm}: one plateau run per seed (research.ppo.train)")
        r.add_argument("--seeds", type=int, nargs="+", default=list(ARM_SEEDS), help="training seeds (default 10-19)")
        r.add_argument("--workers", type=int, default=1, help="seeds trained side by side (one core each)")
        r.add_argument("--out", type=Path, default=None,
                       help=f"default runs/benchmark2-{name} (with --quick runs/benchmark2-{name}-quick)")
        r.add_argument("--quick", action="store_true", help="toy sizes: checks the setup in a minute")
    argv = sys.argv[1:] if argv is None else list(argv)
    ns = p.parse_args(argv)
    ns.argv = argv
    return {"pilot": pilot, "paper-dqn": paper_dqn, "best-shot-screen": best_shot_screen, "best-shot": best_shot,
            "ppo": rate_arm, "residual": rate_arm}[ns.command](ns)


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "benchmark2"))
