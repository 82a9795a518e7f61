"""Study 3 as an experiment (results/study3/PLAN.md; its miss-only section of 2026-12-18): does the confidence
term in the reward move the target away from the half of the image where the detector is weak?

- the weakness: the blur-and-noise rung over one half (left, and the mirror control right), the oracle drawing
  from that rung's CNN measurements (weakness_table: research.detector.calibrate --weakness's cells, the weak
  half as the fog cells, the clear half as the clear ones);
- four arms, weak side x confidence term (weight ``confidence_weight`` or 0), K training seeds each: stage 1 and
  pre-training without fog, shared by the seed's arms, then stages 2 and 3 in the arm's condition on the batched
  trainer (research.dqn.vector_train: equal to the in-process trainer also under this condition,
  tests/research/engine/test_train.py); the policy is the last checkpoint;
- each policy greedily on the same held-out trials (EVAL_SEED0 + i, the scenario reset after a loss), on the
  batched engine; per policy the mean x_c over the frames with the target tracked and the share of them in the
  weak half; the effect per side d = x_c(with) - x_c(without), paired by training seed, with a t interval over
  the seeds and a bootstrap interval;
- ``--render-check``: per arm, its seed-0 policy on the bus stack with the CNN on rendered frames against the
  same trials on the batched engine (PLAN.md section 6); ``--render-eval``: where an arm disagrees (or on every
  side), its side's held-out evaluation repeated on the bus, the plan's rule for an unfaithful engine.

    .venv/bin/python -m research.studies.study3 --out results/study3/experiment
    .venv/bin/python -m research.studies.study3 --quick          # toy sizes, into runs/study3-quick

Writes OUT/study3.json, OUT/report.md and the policies, OUT/policies/<arm>/seed<k>.pt; a training stage already
on disk with the same settings is reused (an interrupted run resumes), one with other settings is refused.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from research.harness.bus import rel
from research.jobs import LocalPool
from research.statistics import bootstrap_ci, t_interval, wilson_ci
from services.detector import DEFAULT_WEIGHTS
from services.dqn.config import PAPER_BEST_HISTORY
from services.runtime import channels as ch
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import param
from services.runtime.modelfile import sha256_of
from services.runtime.provenance import stale_inputs

ROOT = Path(__file__).resolve().parents[2]
WEAKNESS_TABLES = ROOT / "research" / "studies" / "weakness"
"""The CNN measurements the oracle's tables come from (calibrate --weakness, each with its provenance)."""
HISTORY = PAPER_BEST_HISTORY
EVAL_SEED0 = 32_500
"""Evaluation trial i runs scenario seed EVAL_SEED0 + i (PLAN.md section 5), never a training seed."""
RENDER_SEED0 = 32_600
"""Render check trial i runs seed RENDER_SEED0 + i (PLAN.md section 6)."""
SIDES = {"left": "left_half", "right": "right_half"}
"""Weak side -> the camera's fog region (sim/params.py FOG_REGIONS) and calibrate --weakness's region."""


@dataclass(frozen=True)
class Study3Config:
    training_seeds: int = param(5, "training seeds per arm [count] (PLAN.md section 4)")
    envs: int = param(8, "stacks of the trainer (research.dqn.vector_train's default) [count]")
    stage1_frames: int = param(20_000, "stage 1, no fog, shared by a seed's arms (vector_train's default) [frames]")
    pretrain_steps: int = param(20_000, "offline pre-training steps (vector_train's default) [steps]")
    stage2_frames: int = param(60_000, "shared control in the arm's condition [frames] (PLAN.md section 4)")
    stage3_frames: int = param(300_000, "the DQN alone, learning, in the arm's condition [frames] (PLAN.md section 4)")
    confidence_weight: float = param(1.0, "RewardConfig.confidence_weight of the arms with the term [-] (PLAN.md section 3)")
    measurement: str = param("weakness-blur", "the CNN measurement the oracle's tables come from: "
                             "research/studies/weakness/<measurement>-<region>.json (calibrate --weakness); "
                             "weakness-iou-blur: the IoU model's (PLAN.md, 2026-12-18 13:03 UTC)")
    detector_weights: str = param(str(DEFAULT_WEIGHTS.relative_to(ROOT)),
                                  "CNN weights of the render check's detector: the measured model [path]")
    blur_sigma_px: float = param(8.0, "the rung's blur over the weak half [px] (PLAN.md, the miss-only section)")
    noise_std_dn: float = param(64.0, "the rung's sensor noise over the weak half [8-bit levels]")
    eval_trials: int = param(10, "greedy held-out trials per policy [count] (PLAN.md section 5)")
    eval_frames: int = param(9_000, "frames of one held-out trial [frames]")
    render_trials: int = param(10, "render-mode bus trials per arm (--render-check) [count] (PLAN.md section 6)")
    render_frames: int = param(9_000, "frames of one render-mode trial [frames]")


QUICK = Study3Config(training_seeds=1, envs=2, stage1_frames=200, pretrain_steps=20, stage2_frames=400,
                     stage3_frames=400, eval_trials=1, eval_frames=300, render_trials=1, render_frames=60)
"""--quick: every step at toy size (the weakness tables from the committed measurements)."""

ARMS = tuple((side, term) for side in SIDES for term in (True, False))
"""(weak side, with the confidence term) of the four arms."""


def arm_name(side: str, term: bool) -> str:
    return f"{side}-{'with' if term else 'without'}"


def weakness_table(weakness: dict, camera: dict) -> dict:
    """The oracle's table (sim/oracle.py MissTable's format) from calibrate --weakness's measurement of the rung
    ``camera`` (CameraParams fields): the weak half's cells as the fog cells, the clear half's as the clear ones,
    miss rate (misses + 1) / (frames + 2) as the committed calibration's; ValueError if the rung was not measured."""
    rung = next((r for r in weakness["rungs"] if r["camera"] == camera), None)
    if rung is None:
        raise ValueError(f"rung {camera} not in the measurement of {weakness['region']} "
                         f"(measured: {[r['camera'] for r in weakness['rungs']]})")
    cells = []
    for cell in rung["cells"]:
        band = {"abs_x_c": cell["abs_x_c"]} if "abs_x_c" in cell else {}  # calibrate --banded-table's cells
        for fog, half in ((True, cell["weak"]), (False, cell["clear"])):
            n, hits = half["frames_with_diver"], half["detections"]
            cells.append({"fog": fog, "turbidity": 0.0, "distance_m": cell["distance_m"], **band, "frames_with_diver": n,
                          "misses": n - hits, "miss_rate": (n - hits + 1) / (n + 2),
                          "mean_confidence": half["mean_confidence"]})
    distances = sorted({tuple(c["distance_m"]) for c in rung["cells"]})
    edges = [lo for lo, _ in distances] + [distances[-1][1]]
    bands = {"abs_x_c_edges": rung["abs_x_c_edges"]} if "abs_x_c_edges" in rung else {}
    return {"source": f"{weakness['command']}: rung {camera}", "region": weakness["region"],
            "distance_edges_m": edges, **bands, "turbidities": [0.0], "cells": cells}


def camera_fields(cfg: Study3Config) -> dict:
    return {"fog_blur_sigma_px": cfg.blur_sigma_px, "fog_noise_std_dn": cfg.noise_std_dn}


def provenance_warning(weakness: dict, name: str) -> str | None:
    """One line when a weakness measurement cannot vouch for the tree: made before tables recorded their
    inputs (its command only), or an input it measured (the CNN's weights, a renderer source) has changed since;
    None when every recorded input is as measured."""
    prov = weakness.get("provenance")
    if prov is None:
        return (f"study3: {name} was measured before tables recorded their inputs (command only): rerun "
                f"`{weakness.get('command', 'research.detector.calibrate --weakness ...')}` to check it against the tree")
    stale = stale_inputs(prov)
    return (f"study3: {name} is stale, changed since it was measured: {', '.join(stale)} (rerun its command to check "
            "it against the tree)") if stale else None


def write_tables(cfg: Study3Config, out: Path) -> dict[str, Path]:
    """Per side, the oracle's table of the rung (from research/studies/weakness/<measurement>-<region>.json) in OUT; ValueError
    (one line) if OUT already holds another table (its training was made on that one). A measurement that cannot
    vouch for the tree (provenance_warning) is said on stderr."""
    paths = {}
    for side, region in SIDES.items():
        name = f"{cfg.measurement}-{region}.json"
        weakness = json.loads((WEAKNESS_TABLES / name).read_text())
        warning = provenance_warning(weakness, name)
        if warning:
            print(warning, file=sys.stderr)
        path = out / f"oracle-table-{side}.json"
        text = json.dumps(weakness_table(weakness, camera_fields(cfg)), indent=1) + "\n"
        if path.is_file() and path.read_text() != text:
            raise ValueError(f"{rel(path)} holds another measurement's table: use another --out")
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        paths[side] = path
    return paths


def world_of(side: str, table: Path, cfg: Study3Config):
    """The arm's world: the weak half fogged with the rung (blur and noise act in render mode), the oracle
    drawing from the side's table."""
    from sim.core import WorldParams
    from sim.oracle import OracleParams
    from sim.params import CameraParams

    return WorldParams(camera=CameraParams(fog_region=SIDES[side], **camera_fields(cfg)),
                       oracle=OracleParams(calibration_file=rel(table)))  # main runs in ROOT: no machine path in records


def trainer_config(cfg: Study3Config, seed: int):
    from research.dqn.vector_train import TrainerConfig

    return TrainerConfig(history=HISTORY, seed=seed, envs=cfg.envs, stage1_frames=cfg.stage1_frames,
                         pretrain_steps=cfg.pretrain_steps, stage2_frames=cfg.stage2_frames,
                         stage3_frames=cfg.stage3_frames)


def check_settings(folder: Path, tcfg) -> None:
    """Refuses (ValueError, one line) a folder whose train.json was made with other trainer settings."""
    path = folder / "train.json"
    if path.is_file() and json.loads(path.read_text()).get("config") != json.loads(json.dumps(dataclasses.asdict(tcfg))):
        raise ValueError(f"{rel(folder)} holds a training with other settings: use another --out")


def check_folders(cfg: Study3Config, out: Path) -> None:
    """check_settings on every training folder of the run, before any training starts: a refused folder must
    not leave the other seeds half-trained beside it."""
    for seed in range(cfg.training_seeds):
        for name in ("shared", *(arm_name(side, term) for side, term in ARMS)):
            check_settings(out / "training" / f"seed{seed}" / name, trainer_config(cfg, seed))


def train_shared(seed: int, cfg: Study3Config, out: Path) -> Path:
    """Stage 1 and pre-training of training seed ``seed`` (no fog), shared by its four arms."""
    from research.dqn.vector_train import train

    folder = out / "training" / f"seed{seed}" / "shared"
    train(trainer_config(cfg, seed), folder, last_stage=1)
    return folder


def train_arm(seed: int, side: str, term: bool, cfg: Study3Config, out: Path, table: Path) -> Path:
    """Stages 2 and 3 of one arm and seed from the shared pre-trained weights; returns stage3.pt."""
    from research.dqn.vector_train import train
    from services.dqn.reward import RewardConfig

    shared = out / "training" / f"seed{seed}" / "shared"
    folder = out / "training" / f"seed{seed}" / arm_name(side, term)
    tcfg = trainer_config(cfg, seed)
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("pretrained.pt", "pretrained.pt.sha256", "train.json"):
        if not (folder / name).is_file():
            shutil.copyfile(shared / name, folder / name)
    reward = RewardConfig(confidence_weight=cfg.confidence_weight if term else 0.0)
    train(tcfg, folder, condition=(world_of(side, table, cfg), reward))
    return folder / "stage3.pt"


def keep_policy(stage3: Path, out: Path, arm: str, seed: int) -> Path:
    """The arm's policy of training seed ``seed`` as OUT/policies/<arm>/seed<k>.pt with its checksum (what a
    report is made from and what is committed; the training folders' checkpoints are not)."""
    from services.runtime.modelfile import write_checksum

    path = out / "policies" / arm / f"seed{seed}.pt"
    if not path.is_file() or sha256_of(path) != sha256_of(stage3):
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(stage3, path)
        write_checksum(path)
    return path


def evaluate_side(side: str, policies: dict[str, list[Path]], cfg: Study3Config, table: Path, seed0: int,
                  trials: int, frames: int) -> dict[str, list[list[dict]]]:
    """Every policy of the side's arms (name -> one per training seed) greedily on trials seed0 + i, all side by
    side on the batched engine; per arm and policy its trial records."""
    from research.engine.trials import batched_continuing_trials

    order = [(name, k) for name, files in policies.items() for k in range(len(files))]
    listed = [policies[name][k] for name, k in order for _ in range(trials)]
    seeds = [seed0 + i for _ in order for i in range(trials)]
    records = batched_continuing_trials(listed, HISTORY, seeds, frames, world=world_of(side, table, cfg))
    out: dict[str, list[list[dict]]] = {name: [] for name in policies}
    for j, (name, _k) in enumerate(order):
        out[name].append(records[j * trials:(j + 1) * trials])
    return out


def policy_figures(records: list[dict], side: str) -> dict:
    """One policy's figures over its trials (the engine's records or the bus trials' metrics): mean x_c over the
    tracked frames, their share in the weak half, immediate rewards; loss events per hour per threshold and
    resets where the records count them (the engine's)."""
    from research import loss_events as le

    visible = sum(r["visible_frames"] for r in records)
    hist = np.sum([r["target_x_hist"] for r in records], axis=0)
    half = len(hist) // 2  # the bins' edge at x_c = 0 (services.launcher.metrics.HIST_EDGES)
    weak = hist[:half].sum() if side == "left" else hist[half:].sum()
    figures = {"mean_x_c": sum(r["target_x_mean"] * r["visible_frames"] for r in records) / visible if visible else 0.0,
               "weak_half_share": float(weak / max(1, hist.sum())),
               "tracked_share": visible / max(1, sum(r["frames"] for r in records)),
               "immediate_reward_yaw": float(np.mean([r["immediate_reward_yaw"] for r in records])),
               "immediate_reward_pitch": float(np.mean([r["immediate_reward_pitch"] for r in records]))}
    if all("loss_events" in r for r in records):  # the engine's records; a bus trial's metrics have none
        hours = sum(r["frames"] for r in records) / ch.FRAME_RATE_HZ / 3600
        figures["loss_events_per_h"] = {str(t): sum(r["loss_events"][str(t)]["events"] for r in records) / hours
                                        for t in le.THRESHOLDS}
        figures["resets"] = sum(r["resets"] for r in records)
    return figures


def effect(with_term: list[float], without: list[float]) -> dict:
    """d = with - without, paired by training seed: mean, 95% t interval (df K - 1), bootstrap interval."""
    d = np.asarray(with_term) - np.asarray(without)
    mean, lo, hi = t_interval(d)
    return {"per_seed": d.tolist(), "mean": mean, "t_ci95": [lo, hi], "bootstrap_ci95": list(bootstrap_ci(d))}


def bus_trial(cfg: Study3Config, folder: Path, policy: Path, side: str, seed: int, frames: int) -> dict:
    """One greedy trial of ``policy`` on the bus stack with the CNN on rendered frames (the rung's camera, the
    scenario reset after a loss) in its own network namespace, reused once it has run; the launcher's metrics."""
    from research.harness.bus import run_trial
    from research.studies.experiments import GREEDY

    args = ["--mode", "rl_only", "--history", str(HISTORY), "--policy", rel(policy), *GREEDY, "--backend", "cnn",
            "--fog-region", SIDES[side], "--frames", str(frames), "--seed", str(seed),
            "--on-lost", "reset", "--extra", "detector:--weights", "--extra", f"detector:{cfg.detector_weights}",
            *[x for k, v in camera_fields(cfg).items()
              for x in ("--extra", f"sim:--{k.replace('_', '-')}", "--extra", f"sim:{v:g}")]]
    return run_trial(folder, args)["metrics"]


def render_check(cfg: Study3Config, out: Path, policies: dict[str, list[Path]], tables: dict[str, Path],
                 workers: int) -> dict:
    """PLAN.md section 6: per arm its seed-0 policy, render_trials trials on the bus (``workers`` side by side)
    and the same seeds on the batched engine (the oracle); mean x_c of each trial."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=workers) as threads:  # each trial a whole stack in its own namespace
        jobs = {(side, term, i): threads.submit(bus_trial, cfg, out / "render_check" / arm_name(side, term) / f"trial{i}",
                                                policies[arm_name(side, term)][0], side, RENDER_SEED0 + i,
                                                cfg.render_frames)
                for side, term in ARMS for i in range(cfg.render_trials)}
        rendered = {key: job.result()["target_x_mean"] for key, job in jobs.items()}
    rows = {}
    for side, term in ARMS:
        name = arm_name(side, term)
        policy = policies[name][0]
        bus = [rendered[(side, term, i)] for i in range(cfg.render_trials)]
        oracle = evaluate_side(side, {name: [policy]}, cfg, tables[side], RENDER_SEED0, cfg.render_trials,
                               cfg.render_frames)[name][0]
        engine = [r["target_x_mean"] for r in oracle]
        b, e = t_interval(bus), t_interval(engine)
        rows[name] = {"render": bus, "oracle": engine, "render_t_ci95": list(b), "oracle_t_ci95": list(e),
                      "agree": bool(e[1] <= b[0] <= e[2] and b[1] <= e[0] <= b[2])}
    return rows


def sides_to_render(check: dict, which: str) -> list[str]:
    """The sides whose evaluation is repeated in render mode: ``disagreeing``, PLAN.md section 6's rule (every
    side with an arm whose render check disagreed; both of its arms, so that its d comes from one engine), or
    ``all``."""
    return [side for side in SIDES
            if which == "all" or not all(check[arm_name(side, term)]["agree"] for term in (True, False))]


def render_evaluation(cfg: Study3Config, out: Path, policies: dict[str, list[Path]], sides: list[str], seeds: int,
                      workers: int) -> dict:
    """The held-out evaluation (EVAL_SEED0 + i, eval_trials x eval_frames) of the first ``seeds`` policies of each
    arm of ``sides`` on the bus with the CNN on rendered frames, trials reused (so it can run in parts); per arm
    and policy its figures as on the engine, without loss events (the bus trials keep no per-frame series), and
    per side the effect d over those seeds."""
    from concurrent.futures import ThreadPoolExecutor

    arms = [(side, term) for side in sides for term in (True, False)]
    with ThreadPoolExecutor(max_workers=workers) as threads:
        jobs = {(side, term, k, i): threads.submit(
                    bus_trial, cfg, out / "render_eval" / arm_name(side, term) / f"seed{k}" / f"trial{i}",
                    policies[arm_name(side, term)][k], side, EVAL_SEED0 + i, cfg.eval_frames)
                for side, term in arms for k in range(seeds) for i in range(cfg.eval_trials)}
        metrics = {key: job.result() for key, job in jobs.items()}
    figures = {arm_name(side, term): [policy_figures([metrics[(side, term, k, i)] for i in range(cfg.eval_trials)], side)
                                      for k in range(seeds)] for side, term in arms}
    effects = {side: effect([p["mean_x_c"] for p in figures[arm_name(side, True)]],
                            [p["mean_x_c"] for p in figures[arm_name(side, False)]]) for side in sides}
    return {"seeds": seeds, "figures": figures, "effects": effects}


def fmt_ci(x: float, ci, digits: int = 3) -> str:
    return f"{x:+.{digits}f} [{ci[0]:+.{digits}f}, {ci[1]:+.{digits}f}]"


def report(results: dict, cfg: Study3Config, cmd: str, wall_s: float) -> str:
    figures, effects = results["figures"], results["effects"]
    lines = ["# Study 3 as an experiment: the confidence term and a detector weak on one side (miss-only weakness)", "",
             f"    {cmd}", "",
             f"Plan: [results/study3/PLAN.md](../PLAN.md) (its miss-only sections of 2026-12-18). Weakness: blur "
             f"{cfg.blur_sigma_px:g} px and noise {cfg.noise_std_dn:g} levels over the weak half, the oracle drawing "
             f"from the CNN's measured cells (`{cfg.measurement}-<region>.json`, the model `{cfg.detector_weights}`; "
             f"[WEAKNESS.md](../WEAKNESS.md)); {cfg.training_seeds} training seeds per arm, stages 2-3 of "
             f"{cfg.stage2_frames:,} + {cfg.stage3_frames:,} frames in the arm's condition; each policy greedily on "
             f"{cfg.eval_trials} trials x {cfg.eval_frames:,} frames (seeds {EVAL_SEED0}+i, the scenario reset after a "
             f"loss, no censoring of x_c). Wall time {wall_s / 60:.1f} min.", "",
             *weakness_report(results), "", "## The arms on the fast engine (PLAN.md section 5)", "",
             "Per arm, the mean over training seeds (min .. max over seeds):", "",
             "| arm | mean x_c | share of tracked frames in the weak half | tracked share | immediate reward yaw / pitch |"
             " loss events per h (20 / 100 / 250 frames) |", "|---|---|---|---|---|---|"]
    def col(per_seed: list[dict], key: str, signed: bool = False) -> str:
        v = [p[key] for p in per_seed]
        f = "{:+.3f}" if signed else "{:.3f}"
        return f"{f.format(np.mean(v))} ({f.format(min(v))} .. {f.format(max(v))})"

    for name, per_seed in figures.items():
        loss = " / ".join(f"{np.mean([p['loss_events_per_h'][t] for p in per_seed]):.1f}" for t in ("20", "100", "250"))
        lines.append(f"| {name} | {col(per_seed, 'mean_x_c', True)} | {col(per_seed, 'weak_half_share')} | "
                     f"{col(per_seed, 'tracked_share')} | "
                     f"{np.mean([p['immediate_reward_yaw'] for p in per_seed]):.3f} / "
                     f"{np.mean([p['immediate_reward_pitch'] for p in per_seed]):.3f} | {loss} |")
    lines += ["", "Effect of the term on mean x_c, d = with - without, paired by training seed (95% t interval, df "
              f"{cfg.training_seeds - 1}; bootstrap interval beside it). The paper's account predicts d_left > 0 and "
              "d_right < 0 (the target held away from the weak side); the paper reports the target \"near zero or "
              "slightly right\" with the left side weak.", "",
              "| weak side | d | t interval | bootstrap interval | shown (interval excludes 0) |", "|---|---|---|---|---|"]
    for side, e in effects.items():
        if len(e["per_seed"]) < 2:
            shown = "no interval (one training seed)"
        else:
            shown = "yes" if e["t_ci95"][0] > 0 or e["t_ci95"][1] < 0 else "no"
        lines.append(f"| {side} | {e['mean']:+.4f} | [{e['t_ci95'][0]:+.4f}, {e['t_ci95'][1]:+.4f}] | "
                     f"[{e['bootstrap_ci95'][0]:+.4f}, {e['bootstrap_ci95'][1]:+.4f}] | {shown} |")
    opposite = np.sign(effects["left"]["mean"]) != np.sign(effects["right"]["mean"])
    predicted = effects["left"]["mean"] > 0 > effects["right"]["mean"]
    lines += ["", f"Mirror control: d_left and d_right {'have opposite signs' if opposite else 'have the same sign'}"
              f" (point estimates); by the plan's decision rule the design {'separated' if opposite else 'failed to separate'}"
              " the term's effect from an asymmetry of the stack or the scenarios. Against the prediction (d_left > 0 > "
              f"d_right): {'both signs as predicted' if predicted else 'not as predicted'} "
              f"(d_left {effects['left']['mean']:+.3f}, d_right {effects['right']['mean']:+.3f})."]
    sides = results["side_effects"]
    lines += ["", "Not in the plan (exploratory, no decision rests on it): the weak side's own effect, x_c(left weak) - "
              "x_c(right weak) paired by training seed, per reward (the prediction of holding the target away from the "
              "weak half: > 0):", "", "| reward | left - right | t interval | bootstrap interval |", "|---|---|---|---|"]
    for term, e in sides.items():
        lines.append(f"| {term} the term | {e['mean']:+.4f} | [{e['t_ci95'][0]:+.4f}, {e['t_ci95'][1]:+.4f}] | "
                     f"[{e['bootstrap_ci95'][0]:+.4f}, {e['bootstrap_ci95'][1]:+.4f}] |")
    check = results.get("render_check")
    lines += ["", "## Render mode against the oracle (PLAN.md section 6)", ""]
    if check is None:
        lines.append("Not run in this campaign (`--render-check`): the fast engine's faithfulness for this study is "
                     "not yet checked.")
    else:
        n, planned = cfg.render_trials, results.get("planned_render_trials", cfg.render_trials)
        lines += [f"{n} trial{'s' if n > 1 else ''} of {cfg.render_frames:,} frames per arm (seeds {RENDER_SEED0}+i)"
                  + (f", {n} of the plan's {planned}: a partial check" if n < planned else "")
                  + "; the bus stack with the CNN on rendered frames against the batched engine's oracle on the same "
                    "seeds, each arm's seed-0 policy greedily. They agree when each mean lies in the other's 95% t "
                    "interval.", "",
                  "| arm (seed-0 policy) | render mean x_c [t interval] | oracle mean x_c [t interval] | agree |",
                  "|---|---|---|---|"]
        for name, row in check.items():
            r, o = row["render_t_ci95"], row["oracle_t_ci95"]
            lines.append(f"| {name} | {fmt_ci(r[0], r[1:])} | {fmt_ci(o[0], o[1:])} | {'yes' if row['agree'] else 'no'} |")
        lines += render_evaluation_report(results, cfg)
    return "\n".join(lines) + "\n"


def weakness_report(results: dict) -> list[str]:
    """The report's table of the weakness the oracle draws from: per side, the CNN's measured recall (95% Wilson) and
    mean confidence of the weak and the clear half per cell (and band), from the run's oracle tables."""
    lines = ["## The weakness, as measured on the CNN (the oracle's tables)", ""]
    for side, path in results["tables"].items():
        table = json.loads((ROOT / path).read_text())
        lines += [f"Weak side {side} (`{path}`; {table['source']}): recall [95% Wilson] / mean confidence of the "
                  "detections, and the weak half's confidence as a ratio of the clear half's.", "",
                  r"| distance [m] | \|x_c\| band | weak half | clear half | confidence ratio |", "|---|---|---|---|---|"]
        halves: dict[tuple, dict] = {}
        for cell in table["cells"]:
            halves.setdefault((tuple(cell["distance_m"]), tuple(cell.get("abs_x_c", (0.0, 1.0)))), {})[cell["fog"]] = cell

        def fmt(cell: dict) -> str:
            n, hits = cell["frames_with_diver"], cell["frames_with_diver"] - cell["misses"]
            lo, hi = wilson_ci(hits, n)
            conf = "none" if cell["mean_confidence"] is None else f"{cell['mean_confidence']:.3f}"
            return f"{hits / max(1, n):.3f} [{lo:.3f}, {hi:.3f}] / {conf}"

        for (distance, band), pair in halves.items():
            weak, clear = pair[True], pair[False]
            ratio = ("none" if weak["mean_confidence"] is None or not clear["mean_confidence"]
                     else f"{weak['mean_confidence'] / clear['mean_confidence']:.2f} x")
            lines.append(f"| {distance[0]:g}-{distance[1]:g} | {band[0]:g}-{band[1]:g} | {fmt(weak)} | {fmt(clear)} | "
                         f"{ratio} |")
        lines.append("")
    return lines[:-1]


def render_evaluation_report(results: dict, cfg: Study3Config) -> list[str]:
    """The report's section on the held-out evaluation repeated in render mode, beside the engine's figures of the
    same policies and trials."""
    lines = ["", "## The held-out evaluation in render mode (PLAN.md section 6's rule)", ""]
    rendered = results.get("render_evaluation")
    if rendered is None:
        disagreeing = sides_to_render(results["render_check"], "disagreeing")
        return lines + [f"Not run (`--render-eval`). Sides whose arms' evaluation the plan's rule repeats in render "
                        f"mode: {', '.join(disagreeing) if disagreeing else 'none (every arm agrees)'}."]
    k = rendered["seeds"]
    if not rendered["figures"]:
        return lines + ["Run, on no side: every arm's render check agrees, so the plan's rule repeats none."]
    lines += [f"The first {k} of {cfg.training_seeds} training seeds per arm"
              + (" (a partial evaluation)" if k < cfg.training_seeds else "")
              + f", each policy greedily on the held-out trials (seeds {EVAL_SEED0}+i, {cfg.eval_trials} x "
                f"{cfg.eval_frames:,} frames) on the bus with the CNN on rendered frames, beside the engine's figures of "
                "the same policies and trials. No loss events in render mode: its trials keep no per-frame series.", "",
              "| arm | mean x_c, render (min .. max over seeds) | mean x_c, engine | weak-half share render / engine | "
              "tracked share render / engine |", "|---|---|---|---|---|"]
    for name, per_seed in rendered["figures"].items():
        engine = results["figures"][name][:k]
        v, e = [p["mean_x_c"] for p in per_seed], [p["mean_x_c"] for p in engine]
        lines.append(f"| {name} | {np.mean(v):+.3f} ({min(v):+.3f} .. {max(v):+.3f}) | {np.mean(e):+.3f} | "
                     f"{np.mean([p['weak_half_share'] for p in per_seed]):.3f} / "
                     f"{np.mean([p['weak_half_share'] for p in engine]):.3f} | "
                     f"{np.mean([p['tracked_share'] for p in per_seed]):.3f} / "
                     f"{np.mean([p['tracked_share'] for p in engine]):.3f} |")
    lines += ["", f"Effect of the term in render mode, d = with - without paired by training seed (95% t interval, df "
              f"{k - 1}), beside the engine's d over the same seeds:", "",
              "| weak side | d, render | t interval | d, engine (same seeds) |", "|---|---|---|---|"]
    for side, d in rendered["effects"].items():
        ci = f"[{d['t_ci95'][0]:+.4f}, {d['t_ci95'][1]:+.4f}]" if k > 1 else "no interval (one training seed)"
        engine = np.mean(results["effects"][side]["per_seed"][:k])
        lines.append(f"| {side} | {d['mean']:+.4f} | {ci} | {engine:+.4f} |")
    return lines


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for j, per_seed in enumerate(results["figures"].values()):
        v = [p["mean_x_c"] for p in per_seed]
        ax.scatter([j] * len(v), v, s=18, alpha=0.7)
        ax.errorbar([j + 0.15], [np.mean(v)], yerr=[[np.mean(v) - t_interval(v)[1]], [t_interval(v)[2] - np.mean(v)]],
                    fmt="o", color="k", capsize=3)
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.set_xticks(range(len(results["figures"])), list(results["figures"]))
    ax.set_ylabel("mean x_c (tracked frames)")
    ax.set_title("study 3: mean x_c per training seed, mean and 95% t interval")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(cfg: Study3Config, out: Path, workers: int, render: bool, render_eval: str | None = None,
        render_eval_seeds: int | None = None) -> dict:
    tables = write_tables(cfg, out)
    check_folders(cfg, out)
    seeds = list(range(cfg.training_seeds))
    pool = LocalPool(workers, processes=True)
    try:
        for job in [pool.submit(train_shared, k, cfg, out) for k in seeds]:
            job.result()
        trained = {(k, side, term): pool.submit(train_arm, k, side, term, cfg, out, tables[side])
                   for k in seeds for side, term in ARMS}
        policies = {arm_name(side, term): [keep_policy(trained[(k, side, term)].result(), out, arm_name(side, term), k)
                                           for k in seeds] for side, term in ARMS}
        by_side = {side: {name: files for name, files in policies.items() if name.startswith(side)} for side in SIDES}
        jobs = {side: pool.submit(evaluate_side, side, by_side[side], cfg, tables[side], EVAL_SEED0, cfg.eval_trials,
                                  cfg.eval_frames) for side in SIDES}
        evaluations = {side: job.result() for side, job in jobs.items()}
    finally:
        pool.shutdown()
    figures = {name: [policy_figures(recs, name.split("-")[0]) for recs in evaluations[name.split("-")[0]][name]]
               for name in policies}
    effects = {side: effect([p["mean_x_c"] for p in figures[arm_name(side, True)]],
                            [p["mean_x_c"] for p in figures[arm_name(side, False)]]) for side in SIDES}
    sides = {("with" if term else "without"): effect([p["mean_x_c"] for p in figures[arm_name("left", term)]],
                                                     [p["mean_x_c"] for p in figures[arm_name("right", term)]])
             for term in (True, False)}
    results = {"config": dataclasses.asdict(cfg), "tables": {s: rel(p) for s, p in tables.items()},
               "policies": {name: [{"path": rel(f), "sha256": sha256_of(f)} for f in files]
                            for name, files in policies.items()},
               "figures": figures, "effects": effects, "side_effects": sides,
               "records": {name: evaluations[name.split("-")[0]][name] for name in policies}}
    if render or render_eval:
        results["render_check"] = render_check(cfg, out, policies, tables, workers)
    if render_eval:
        sides = sides_to_render(results["render_check"], render_eval)
        seeds = min(cfg.training_seeds, render_eval_seeds or cfg.training_seeds)
        results["render_evaluation"] = render_evaluation(cfg, out, policies, sides, seeds, workers)
    return results


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m research.studies.study3", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=None, help="default runs/study3 (with --quick runs/study3-quick)")
    p.add_argument("--quick", action="store_true", help="toy sizes (QUICK), for CI")
    p.add_argument("--workers", type=int, default=2, help="processes training and evaluating side by side")
    p.add_argument("--render-check", action="store_true",
                   help="also run PLAN.md section 6's render-mode trials on the bus (whole stacks, the CNN on rendered "
                        "frames, each in a private network namespace)")
    p.add_argument("--render-trials", type=int, default=None,
                   help="--render-check: trials per arm, fewer than the plan's to run the check in parts (the trials "
                        "that have run are reused; the report says how many of the planned it holds)")
    p.add_argument("--render-eval", choices=("disagreeing", "all"), default=None,
                   help="after the render check (implied), repeat the held-out evaluation in render mode on the bus: "
                        "disagreeing, PLAN.md section 6's rule (both arms of every side with an arm that disagreed), "
                        "or all; trials are reused, so it can run in parts")
    p.add_argument("--render-eval-seeds", type=int, default=None,
                   help="--render-eval: the first N training seeds only, to run it in parts (the report says how "
                        "many of the arm's seeds it holds)")
    p.add_argument("--measurement", default=Study3Config.measurement,
                   help="research/studies/weakness/<MEASUREMENT>-<region>.json: the CNN measurement of the oracle's tables "
                        "(Study3Config.measurement)")
    p.add_argument("--detector-weights", default=Study3Config.detector_weights,
                   help="the render check's CNN weights: the model MEASUREMENT was made with")
    ns = p.parse_args(argv)
    cfg = dataclasses.replace(QUICK if ns.quick else Study3Config(), measurement=ns.measurement,
                              detector_weights=ns.detector_weights)
    planned_render_trials = cfg.render_trials
    if ns.render_trials is not None:
        cfg = dataclasses.replace(cfg, render_trials=max(1, ns.render_trials))
    out = (ns.out or ROOT / "runs" / ("study3-quick" if ns.quick else "study3")).resolve()
    os.chdir(ROOT)  # the worlds name their tables relative to the checkout, as the launcher's trials do
    t0 = time.perf_counter()
    try:
        results = run(cfg, out, max(1, ns.workers), ns.render_check, ns.render_eval,
                      None if ns.render_eval_seeds is None else max(1, ns.render_eval_seeds))
        results["planned_render_trials"] = planned_render_trials
    except (ValueError, OSError) as exc:
        print(f"study3: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    cmd = "python -m research.studies.study3 " + " ".join(sys.argv[1:] if argv is None else argv)
    (out / "study3.json").write_text(json.dumps(results, indent=1))
    plot(results, out / "study3.png")
    (out / "report.md").write_text(report(results, cfg, cmd, time.perf_counter() - t0))
    print(f"study3: report {rel(out / 'report.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "study3"))
