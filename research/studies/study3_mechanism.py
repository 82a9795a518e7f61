"""Study 3 as a test of its mechanism (results/study3/PLAN.md, its section of 2026-12-25; issue 44): does the
confidence term in the reward hold the target away from the half of the image whose confidence the controller
sees lowered?

Three conditions, each with four arms (weak side left or right, the mirror; with or without the term):
- ``factor``: the detector reports the weak half's confidence times ``confidence_factor`` (0.5), recall unchanged
  (services/detector/core.py ``weak_half``: after the min-confidence gate), on the nominal oracle;
- ``misses``: the measured miss-only weakness (the banded IoU model's tables, ``measurement``), the confidence as
  measured;
- ``both``: the misses' tables and the factor.
Per arm and training seed the paper-faithful DQN H = 20 curriculum (stage 1 and pre-training shared by the
seed's arms, stages 2 and 3 in the arm's condition, research/studies/study3.py's trainer), each policy greedily
on the held-out trials on the batched engine. d = mean x_c with the term minus without, paired by training
seed, signed toward the clear half (positive: held away from the weak half); the mirror contrast, the mean of
the two sides' d per seed, is each condition's primary estimate (t interval over seeds, Holm over the
conditions); beside it the static model's prediction (research/studies/study3_model.py) from the without-term
policies' measured spread and clear-half confidence.

    .venv/bin/python -m research.studies.study3_mechanism pilot --out results/study3/mechanism-pilot --workers 2
    .venv/bin/python -m research.studies.study3_mechanism main --seeds N --out results/study3/mechanism --workers 2
    .venv/bin/python -m research.studies.study3_mechanism pilot --quick      # toy sizes, into runs/

``pilot``: the plan's pilot, condition ``factor`` on training seeds 30-34; it measures the per-seed SD of d
and the spread sigma, makes the prediction again with them and gives the seeds per arm the plan's rule asks.
``main``: every condition on training seeds 40 .. 40 + N - 1. Each writes OUT/mechanism.json and OUT/report.md;
training stages on disk with the same settings are reused (an interrupted run resumes).
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from research.harness.bus import rel
from research.jobs import LocalPool
from research.statistics import t_interval
from research.studies import study3
from research.studies.study3_model import predicted_shift
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import param
from services.runtime.modelfile import sha256_of

ROOT = Path(__file__).resolve().parents[2]
CONDITIONS = ("factor", "misses", "both")
PILOT_SEED0, MAIN_SEED0 = 30, 40
"""PLAN.md 2026-12-25: the pilot's training seeds 30-34, the main run's 40-79."""
MIN_SEEDS, MAX_SEEDS = 20, 40
"""PLAN.md 2026-12-25: seeds per arm, at least and at most."""
POWER, ALPHA = 0.8, 0.05


@dataclass(frozen=True)
class MechanismConfig:
    seed0: int = param(PILOT_SEED0, "first training seed [-]")
    training_seeds: int = param(5, "training seeds per arm [count]")
    envs: int = param(8, "stacks of the trainer [count]")
    stage1_frames: int = param(20_000, "stage 1, the nominal world, shared by a seed's arms [frames]")
    pretrain_steps: int = param(20_000, "offline pre-training steps [steps]")
    stage2_frames: int = param(60_000, "shared control in the arm's condition [frames]")
    stage3_frames: int = param(300_000, "the DQN alone, learning, in the arm's condition [frames]")
    confidence_weight: float = param(1.0, "RewardConfig.confidence_weight of the arms with the term [-]")
    confidence_factor: float = param(0.5, "the weak half's confidence factor of factor and both [-] (fixed by the plan)")
    measurement: str = param("weakness-iou-banded", "the miss-only weakness of misses and both: "
                                                    "research/studies/weakness/<measurement>-<region>.json")
    eval_trials: int = param(10, "greedy held-out trials per policy [count]")
    eval_frames: int = param(9_000, "frames of one held-out trial [frames]")
    render_trials: int = param(10, "the render check: bus trials per arm of factor, the CNN on rendered frames [count]")
    render_frames: int = param(9_000, "frames of one render-check trial [frames]")

    def study3(self) -> study3.Study3Config:
        """The settings study 3's trainer and tables read (its blur and noise of the weak half: render mode)."""
        return study3.Study3Config(training_seeds=self.training_seeds, envs=self.envs, stage1_frames=self.stage1_frames,
                                   pretrain_steps=self.pretrain_steps, stage2_frames=self.stage2_frames,
                                   stage3_frames=self.stage3_frames, confidence_weight=self.confidence_weight,
                                   measurement=self.measurement)


QUICK = MechanismConfig(training_seeds=2, envs=2, stage1_frames=200, pretrain_steps=20, stage2_frames=400,
                        stage3_frames=400, eval_trials=2, eval_frames=300, render_trials=2, render_frames=60)
"""--quick: every step at toy size; its figures mean nothing."""


def seeds_of(cfg: MechanismConfig) -> list[int]:
    return list(range(cfg.seed0, cfg.seed0 + cfg.training_seeds))


def condition(cfg: MechanismConfig, name: str, side: str, term: bool, tables: dict[str, Path]):
    """The arm's Condition (research.dqn.vector_train): world, reward, detector settings."""
    from research.dqn.vector_train import Condition
    from services.detector.core import DetectorConfig
    from services.dqn.reward import RewardConfig
    from sim.core import WorldParams

    world = WorldParams() if name == "factor" else study3.world_of(side, tables[side], cfg.study3())
    detector = (DetectorConfig(weak_half=study3.SIDES[side], weak_half_confidence_factor=cfg.confidence_factor)
                if name in ("factor", "both") else DetectorConfig())
    return Condition(world, RewardConfig(confidence_weight=cfg.confidence_weight if term else 0.0), detector)


def train_shared(seed: int, cfg: MechanismConfig, out: Path) -> Path:
    from research.dqn.vector_train import train

    folder = out / "training" / f"seed{seed}" / "shared"
    train(study3.trainer_config(cfg.study3(), seed), folder, last_stage=1)
    return folder


def train_arm(seed: int, name: str, side: str, term: bool, cfg: MechanismConfig, out: Path,
              tables: dict[str, Path]) -> Path:
    """Stages 2 and 3 of one arm and seed from the seed's shared pre-trained weights; returns its policy."""
    import shutil

    from research.dqn.vector_train import train

    shared = out / "training" / f"seed{seed}" / "shared"
    folder = out / "training" / f"seed{seed}" / name / study3.arm_name(side, term)
    folder.mkdir(parents=True, exist_ok=True)
    for file in ("pretrained.pt", "pretrained.pt.sha256", "train.json"):
        if not (folder / file).is_file():
            shutil.copyfile(shared / file, folder / file)
    train(study3.trainer_config(cfg.study3(), seed), folder, condition=condition(cfg, name, side, term, tables))
    return study3.keep_policy(folder / "stage3.pt", out / name, study3.arm_name(side, term), seed)


def evaluate(policies: list[Path], cfg: MechanismConfig, name: str, side: str, tables: dict[str, Path],
             seed0: int = study3.EVAL_SEED0, trials: int | None = None, frames: int | None = None) -> list[list[dict]]:
    """Each policy greedily on the held-out trials (seeds seed0 + i; eval_trials x eval_frames unless given) in its
    arm's condition, side by side on the batched engine."""
    from research.engine.trials import batched_continuing_trials

    trials, frames = trials or cfg.eval_trials, frames or cfg.eval_frames
    world, _reward, detector = condition(cfg, name, side, True, tables)
    listed = [p for p in policies for _ in range(trials)]
    seeds = [seed0 + i for _ in policies for i in range(trials)]
    records = batched_continuing_trials(listed, study3.HISTORY, seeds, frames, world=world, detector=detector)
    return [records[k * trials:(k + 1) * trials] for k in range(len(policies))]


def render_trial(cfg: MechanismConfig, folder: Path, policy: Path, side: str, seed: int) -> dict:
    """One greedy trial of *factor* on the bus (services.launcher: a whole stack in a private namespace), the CNN
    on rendered frames with the detector's weak-half factor; its TrialMetrics summary (a finished trial with the
    same arguments and policy is reused)."""
    from research.harness.bus import run_trial
    from research.studies.experiments import GREEDY

    args = ["--mode", "rl_only", "--history", str(study3.HISTORY), "--policy", rel(policy), *GREEDY,
            "--backend", "cnn", "--frames", str(cfg.render_frames), "--seed", str(seed), "--on-lost", "reset",
            "--extra", "detector:--weights", "--extra", f"detector:{study3.Study3Config.detector_weights}",
            "--extra", "detector:--weak-half", "--extra", f"detector:{study3.SIDES[side]}",
            "--extra", "detector:--weak-half-confidence-factor", "--extra", f"detector:{cfg.confidence_factor:g}"]
    return run_trial(folder, args)["metrics"]


def render_check(results: dict, out: Path, workers: int) -> dict:
    """PLAN.md's render-mode check of *factor*: per arm its first training seed's policy, render_trials bus trials
    (RENDER_SEED0 + i) and the same seeds and length on the batched engine (the oracle, the same factor); per arm
    each trial's mean x_c on both, their 95% bootstrap intervals, and whether each mean lies in the other's
    interval (the engine's parity rule, research/engine/parity.py)."""
    from concurrent.futures import ThreadPoolExecutor

    from research.statistics import bootstrap_ci

    cfg = MechanismConfig(**results["config"])
    policies = {arm: ROOT / entries[0]["path"] for arm, entries in results["conditions"]["factor"]["policies"].items()}
    with ThreadPoolExecutor(max_workers=workers) as threads:  # each trial a whole stack in its own namespace
        jobs = {(side, term, i): threads.submit(render_trial, cfg, out / "render_check" / study3.arm_name(side, term) /
                                                f"trial{i}", policies[study3.arm_name(side, term)], side,
                                                study3.RENDER_SEED0 + i)
                for side, term in study3.ARMS for i in range(cfg.render_trials)}
        rendered = {key: job.result()["target_x_mean"] for key, job in jobs.items()}
    rows = {}
    for side, term in study3.ARMS:
        name = study3.arm_name(side, term)
        bus = [rendered[(side, term, i)] for i in range(cfg.render_trials)]
        engine = [r["target_x_mean"] for r in evaluate([policies[name]], cfg, "factor", side, {}, study3.RENDER_SEED0,
                                                       cfg.render_trials, cfg.render_frames)[0]]
        b, e = bootstrap_ci(bus), bootstrap_ci(engine)
        rows[name] = {"policy": rel(policies[name]), "render": bus, "engine": engine, "render_ci95": list(b),
                      "engine_ci95": list(e), "agree": bool(e[0] <= np.mean(bus) <= e[1] and b[0] <= np.mean(engine) <= b[1])}
    return {"trials": cfg.render_trials, "frames": cfg.render_frames, "seed0": study3.RENDER_SEED0, "arms": rows}


def spread(records: list[dict]) -> float:
    """The per-frame SD of x_c over the tracked frames, from the trials' x_c histograms (bin centres, Sheppard's
    correction for the bins' width)."""
    hist = np.sum([r["target_x_hist"] for r in records], axis=0).astype(float)
    edges = np.linspace(-1.0, 1.0, len(hist) + 1)
    centres = (edges[:-1] + edges[1:]) / 2
    n = hist.sum()
    mean = float((hist * centres).sum() / n)
    var = float((hist * (centres - mean) ** 2).sum() / n) - (edges[1] - edges[0]) ** 2 / 12
    return math.sqrt(max(var, 0.0))


def figures_of(records: list[dict], side: str) -> dict:
    f = study3.policy_figures(records, side)
    f["spread"] = spread(records)
    visible = sum(r["visible_frames"] for r in records)
    f["confidence_mean"] = sum(r["confidence_mean"] * r["visible_frames"] for r in records) / visible if visible else 0.0
    return f


def toward_clear(side: str) -> float:
    """The sign that makes a shift toward the clear half positive (left weak: +x is clear)."""
    return 1.0 if side == "left" else -1.0


def condition_results(figures: dict[str, list[dict]], cfg: MechanismConfig, name: str) -> dict:
    """Per side the signed d per seed with its t interval, the mirror contrast per seed with its t interval and
    two-sided p, and the static model's prediction from the without-term arms' spread and clear-half confidence."""
    out: dict = {"sides": {}}
    for side in study3.SIDES:
        with_term = [p["mean_x_c"] for p in figures[study3.arm_name(side, True)]]
        without = [p["mean_x_c"] for p in figures[study3.arm_name(side, False)]]
        d = toward_clear(side) * (np.asarray(with_term) - np.asarray(without))
        out["sides"][side] = {"per_seed": d.tolist(), "t_ci95": list(t_interval(d))}
    mirror = (np.asarray(out["sides"]["left"]["per_seed"]) + np.asarray(out["sides"]["right"]["per_seed"])) / 2
    out["mirror"] = {"per_seed": mirror.tolist(), "t_ci95": list(t_interval(mirror)),
                     "p": float(stats.ttest_1samp(mirror, 0.0).pvalue) if len(mirror) > 1 else float("nan")}
    without_all = [p for side in study3.SIDES for p in figures[study3.arm_name(side, False)]]
    sigma = float(np.mean([p["spread"] for p in without_all]))
    factor = cfg.confidence_factor if name in ("factor", "both") else 1.0
    # the mean confidence seen is c (1 - (1 - f) s) with weak-half share s: the clear half's c from the two
    clear = float(np.mean([p["confidence_mean"] / (1 - (1 - factor) * p["weak_half_share"]) for p in without_all]))
    out["prediction"] = {"sigma": sigma, "clear_confidence": clear, "factor": factor,
                         "d": predicted_shift(sigma, cfg.confidence_weight, clear, factor) if factor < 1 else 0.0}
    return out


def seeds_needed(sd: float, d: float, sd_mirror: float | None = None) -> dict:
    """PLAN.md's rule: n = ceil(2 ((z_0.975 + z_0.8) SD / d)^2), per side and with the mirror, clipped to [20, 40];
    and the smallest d 40 seeds detect. The mirror's SD is the larger of SD / sqrt 2 (independent sides) and the
    measured SD of the per-seed mirror values ``sd_mirror``: a seed's two sides share its stage 1, so they need
    not be independent."""
    z = stats.norm.ppf(1 - ALPHA / 2) + stats.norm.ppf(POWER)
    mirror = max(sd / math.sqrt(2), sd_mirror or 0.0)

    def n(s: float) -> int:
        return math.ceil(2 * (z * s / d) ** 2) if d > 0 else MAX_SEEDS + 1

    return {"per_side": n(sd), "mirror": n(mirror), "mirror_sd": mirror,
            "chosen": min(MAX_SEEDS, max(MIN_SEEDS, n(mirror))),
            "detectable_d_at_40": {"per_side": z * sd * math.sqrt(2 / MAX_SEEDS),
                                   "mirror": z * mirror * math.sqrt(2 / MAX_SEEDS)}}


def holm(pvalues: dict[str, float]) -> dict[str, float]:
    """Holm's step-down adjusted p values (m = the number of conditions)."""
    order = sorted(pvalues, key=lambda k: pvalues[k])
    adjusted, running = {}, 0.0
    for rank, key in enumerate(order):
        running = max(running, min(1.0, (len(order) - rank) * pvalues[key]))
        adjusted[key] = running
    return adjusted


def run(cfg: MechanismConfig, names: tuple[str, ...], out: Path, workers: int) -> dict:
    tables = study3.write_tables(cfg.study3(), out) if set(names) & {"misses", "both"} else {}
    seeds = seeds_of(cfg)
    arms = [(name, side, term) for name in names for side, term in study3.ARMS]
    pool = LocalPool(workers, processes=True)
    try:
        for job in [pool.submit(train_shared, k, cfg, out) for k in seeds]:
            job.result()
        trained = {(k, *arm): pool.submit(train_arm, k, *arm, cfg, out, tables) for k in seeds for arm in arms}
        policies = {arm: [trained[(k, *arm)].result() for k in seeds] for arm in arms}
        jobs = {arm: pool.submit(evaluate, policies[arm], cfg, arm[0], arm[1], tables) for arm in arms}
        records = {arm: job.result() for arm, job in jobs.items()}
    finally:
        pool.shutdown()
    results: dict = {"config": dataclasses.asdict(cfg), "seeds": seeds, "conditions": {},
                     "tables": {s: rel(p) for s, p in tables.items()}}
    for name in names:
        figures = {study3.arm_name(side, term): [figures_of(r, side) for r in records[(name, side, term)]]
                   for side, term in study3.ARMS}
        results["conditions"][name] = {
            **condition_results(figures, cfg, name), "figures": figures,
            "policies": {study3.arm_name(side, term): [{"path": rel(p), "sha256": sha256_of(p)}
                                                       for p in policies[(name, side, term)]]
                         for side, term in study3.ARMS}}
    if len(names) > 1:
        adjusted = holm({n: results["conditions"][n]["mirror"]["p"] for n in names})
        for n in names:
            results["conditions"][n]["mirror"]["p_holm"] = adjusted[n]
    if names == ("factor",):  # the pilot: the seeds the main run needs
        c = results["conditions"]["factor"]
        several = len(seeds) > 1
        sd = float(np.mean([np.std(c["sides"][s]["per_seed"], ddof=1) for s in study3.SIDES])) if several else 0.0
        sd_mirror = float(np.std(c["mirror"]["per_seed"], ddof=1)) if several else 0.0
        results["power"] = {"sd_of_d": sd, "measured_mirror_sd": sd_mirror, "d_pred": c["prediction"]["d"],
                            **seeds_needed(sd, c["prediction"]["d"], sd_mirror)}
    return results


def both_sides(c: dict, term: bool, value) -> float:
    """A condition's mean of ``value`` over both sides' policies with (or without) the term."""
    return float(np.mean([value(p) for s in study3.SIDES for p in c["figures"][study3.arm_name(s, term)]]))


def report(results: dict, cmd: str, wall_s: float) -> str:
    cfg = results["config"]
    lines = ["# Study 3, the mechanism: a stated confidence factor on the weak half", "", f"    {cmd}", "",
             "The confidence the controller saw: the detector's reported confidence (the oracle's, the nominal table; "
             f"misses and both: the measured `{cfg['measurement']}` tables), times {cfg['confidence_factor']} in the weak "
             "half in factor and both (after the min-confidence gate, so recall is unchanged), which SORT then "
             "filters (a missed frame carries the filter's predicted confidence). Plan: "
             "[results/study3/PLAN.md](../PLAN.md), its section of 2026-12-25.", "",
             f"Training seeds {results['seeds'][0]}-{results['seeds'][-1]} per arm; stages 2-3 of "
             f"{cfg['stage2_frames']:,} + {cfg['stage3_frames']:,} frames in the arm's condition; each policy "
             f"greedily on {cfg['eval_trials']} trials x {cfg['eval_frames']:,} frames (seeds {study3.EVAL_SEED0}+i) on "
             f"the batched engine. Wall time {wall_s / 60:.1f} min. d > 0: the target held away from the weak half.",
             "", "| condition | d, weak left [t interval] | d, weak right [t interval] | mirror contrast [t interval] | "
             "p (Holm) | predicted d (sigma, clear confidence) | weak-half share with / without | "
             "250-frame losses per h with / without |", "|---|---|---|---|---|---|---|---|"]
    for name, c in results["conditions"].items():
        def ci(e):
            return f"{np.mean(e['per_seed']):+.3f} [{e['t_ci95'][1]:+.3f}, {e['t_ci95'][2]:+.3f}]"

        share = " / ".join(f"{both_sides(c, t, lambda p: p['weak_half_share']):.3f}" for t in (True, False))
        losses = " / ".join(f"{both_sides(c, t, lambda p: p['loss_events_per_h']['250']):.2f}" for t in (True, False))
        m = c["mirror"]
        p = f"{m['p']:.3g}" + (f" ({m['p_holm']:.3g})" if "p_holm" in m else "")
        pr = c["prediction"]
        lines.append(f"| {name} | {ci(c['sides']['left'])} | {ci(c['sides']['right'])} | {ci(m)} | {p} | "
                     f"{pr['d']:+.3f} ({pr['sigma']:.3f}, {pr['clear_confidence']:.3f}) | {share} | {losses} |")
    if "render_check" in results:
        rc = results["render_check"]
        lines += ["", f"**The render-mode check of factor** ({rc['trials']} bus trials per arm of {rc['frames']:,} frames, "
                  f"seeds {rc['seed0']}+i, the CNN on rendered frames with the detector's weak-half factor, beside the "
                  "same seeds on the batched engine; the engine's parity rule: each mean inside the other's 95% "
                  "bootstrap interval):", "", "| arm | policy | mean x_c, bus [interval] | mean x_c, engine [interval] "
                  "| agree |", "|---|---|---|---|---|"]
        for arm, r in rc["arms"].items():
            lines.append(f"| {arm} | `{r['policy']}` | {np.mean(r['render']):+.3f} [{r['render_ci95'][0]:+.3f}, "
                         f"{r['render_ci95'][1]:+.3f}] | {np.mean(r['engine']):+.3f} [{r['engine_ci95'][0]:+.3f}, "
                         f"{r['engine_ci95'][1]:+.3f}] | {'yes' if r['agree'] else 'no'} |")
    if "power" in results:
        pw = results["power"]
        lines += ["", f"**The pilot's power calculation** (PLAN.md's rule, two-sided {ALPHA}, power {POWER}): SD of d over "
                  f"seeds {pw['sd_of_d']:.3f} (mean of the two sides), the mirror's {pw['mirror_sd']:.3f} (the larger of "
                  f"that / sqrt 2 and its measured {pw['measured_mirror_sd']:.3f}), predicted d {pw['d_pred']:+.3f}: "
                  f"{pw['per_side']} seeds per side, {pw['mirror']} with the mirror; **the main run takes {pw['chosen']} "
                  "per arm** "
                  f"(clipped to [{MIN_SEEDS}, {MAX_SEEDS}]). 40 seeds detect d = {pw['detectable_d_at_40']['per_side']:.3f} "
                  f"per side, {pw['detectable_d_at_40']['mirror']:.3f} with the mirror."]
    return "\n".join(lines) + "\n"


def add_render_check(out: Path | None, workers: int) -> int:
    """``render``: the render check of the run in OUT, written into OUT/mechanism.json and OUT/report.md."""
    try:
        results = json.loads((out / "mechanism.json").read_text())
        import os

        os.chdir(ROOT)  # the policies' paths are relative to the checkout
        results["render_check"] = render_check(results, out.resolve(), workers)
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        print(f"study3_mechanism: render needs --out, a run's folder with its mechanism.json and the factor "
              f"policies ({type(exc).__name__}: {(str(exc).splitlines() or [''])[0]})", file=sys.stderr)
        return 2
    (out / "mechanism.json").write_text(json.dumps(results, indent=1))
    return rewrite_report(out)


def rewrite_report(out: Path | None) -> int:
    """OUT/report.md from OUT/mechanism.json alone (its command and wall time included): a committed run's report
    regenerates from the committed summary, byte for byte (tests/research/studies/test_study3_mechanism.py)."""
    if out is None:
        print("study3_mechanism: report needs --out, the folder of a run's mechanism.json", file=sys.stderr)
        return 2
    try:
        results = json.loads((out / "mechanism.json").read_text())
        text = report(results, results["command"], results["wall_s"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"study3_mechanism: {out / 'mechanism.json'}: not a run's summary ({type(exc).__name__}: "
              f"{(str(exc).splitlines() or [''])[0]})", file=sys.stderr)
        return 2
    (out / "report.md").write_text(text)
    print(f"study3_mechanism: report {rel(out / 'report.md')}")
    return 0


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m research.studies.study3_mechanism", description=__doc__.split("\n\n")[0])
    p.add_argument("design", choices=("pilot", "main", "render", "report"),
                   help="the pilot (factor, seeds 30-34), the main run, render: the render-mode check of factor on "
                        "the bus for the run in OUT (its trials reused, so it can run in parts), or report: "
                        "OUT/report.md again from OUT/mechanism.json (nothing runs)")
    p.add_argument("--seeds", type=int, default=None, help="main: training seeds per arm (the pilot's number)")
    p.add_argument("--out", type=Path, default=None, help="default runs/study3-mechanism-<design>[-quick]")
    p.add_argument("--quick", action="store_true", help="toy sizes (QUICK), for CI")
    p.add_argument("--workers", type=int, default=2, help="processes training and evaluating side by side")
    argv = sys.argv[1:] if argv is None else list(argv)
    ns = p.parse_args(argv)
    if ns.design == "report":
        return rewrite_report(ns.out)
    if ns.design == "render":
        return add_render_check(ns.out, max(1, ns.workers))
    base = QUICK if ns.quick else MechanismConfig()
    if ns.design == "pilot":
        cfg, names = dataclasses.replace(base, seed0=PILOT_SEED0), ("factor",)
    else:
        if ns.seeds is None or not (1 if ns.quick else MIN_SEEDS) <= ns.seeds <= MAX_SEEDS:
            print(f"study3_mechanism: main needs --seeds N, {MIN_SEEDS} <= N <= {MAX_SEEDS} (the pilot's power "
                  "calculation)", file=sys.stderr)
            return 2
        cfg, names = dataclasses.replace(base, seed0=MAIN_SEED0, training_seeds=ns.seeds), CONDITIONS
    out = (ns.out or ROOT / "runs" / f"study3-mechanism-{ns.design}{'-quick' if ns.quick else ''}").resolve()
    import os

    os.chdir(ROOT)  # the worlds name their tables relative to the checkout
    t0 = time.perf_counter()
    try:
        results = run(cfg, names, out, max(1, ns.workers))
    except (ValueError, OSError) as exc:
        print(f"study3_mechanism: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    results["command"] = "python -m research.studies.study3_mechanism " + " ".join(argv)
    results["wall_s"] = round(time.perf_counter() - t0, 1)
    out.mkdir(parents=True, exist_ok=True)
    (out / "mechanism.json").write_text(json.dumps(results, indent=1))
    (out / "report.md").write_text(report(results, results["command"], results["wall_s"]))
    print(f"study3_mechanism: report {rel(out / 'report.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "study3_mechanism"))
