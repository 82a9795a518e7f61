"""The benchmark of results/benchmark/PLAN.md as one command: the difficulty ladder L0-L6, loss events per
hour per level and controller with exact Poisson CIs, the rate ratio DQN / PID with its bootstrap CI, the
log-rank test of time to first loss and the immediate reward per axis; a report with plots.

    .venv/bin/python -m research.studies.experiments benchmark --quick          # CI: 2 levels, short trials
    .venv/bin/python -m research.studies.experiments benchmark --trials 4 --frames 9000 --out runs/benchmark-small
    .venv/bin/python -m research.studies.benchmark ...                          # the same, directly

What this is and is not: the arms are the PID with its configured gains (the plan's equal-tuning search,
section 7, is not run here) and the shipped DQN policies H = 5, 10, 20, 30 (services/dqn/policies, one
training seed each, not trained to the plan's plateau, section 8), greedy; the trials run on the batched
engine (research.engine.evaluate's BatchedWorld + BatchControl, the in-process stack's trials exactly), not
on the bus stack the plan's evaluation needs. So the report is a pilot-like look at the ladder, never the
plan's confirmatory run; its seeds are the pilot class (s mod 1000 in 900-999; the evaluation class, 10,500+,
stays unused, as the plan requires).

Trials continue after a loss beyond recovery: the scenario is reset with the next restart seed
(services.launcher.lost_target.reset_seed: the bus launcher's ``--on-lost reset``), the controllers carry
on, and every frame's lost flag is kept, so that research/studies/loss_events.py counts the loss events at
20, 100 and 250 frames, their exposure and the time to first loss (censored) per trial.

Levels: ``LEVELS`` gives each as WorldParams overrides (group -> field -> value), exactly PLAN.md section
3; ``level_world`` builds them (an unknown field raises), ``level_sim_flags`` gives the same as the sim
service's flags (the bus stack's ``--extra sim:TOKEN``). Every parameter a level names reaches the batched
engine through the shared sim functions: the diver's speeds, segment durations and turn rate through
sim.diver.DiverBatch; the water's current, gusts and waves through sim.dynamics.water_draws / water_state;
buoyancy_coef and transport_delay_s through sim.dynamics.CoupledModel / delay_steps; turbidity through
sim.camera.attenuation_map and the oracle's miss table; miss_rate_scale and latency_frames through
sim.oracle.OracleBatch (tests/research/studies/test_benchmark.py checks L6, all of them at once, frame by
frame against the in-process PyBullet stack). ``BATCHED_UNSUPPORTED`` is therefore empty; a level listed
there would run on the in-process engine with its reason in the report.

Outputs under --out (default runs/benchmark, with --quick runs/benchmark-quick; results/ only when --out
says so): report.md, benchmark.json (every figure of the report), rates.png, reward.png, and per level and
arm trials.json (every trial's loss events, exposure, times to first loss, lost runs and rewards), reused by
a later run that asks for the same trials (resumable).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from research.studies import loss_events as le
from research.studies.statistics import bootstrap_ci
from services.dqn.config import PAPER_HISTORIES, shipped_policy
from services.launcher.lost_target import lost_beyond_recovery_now, reset_seed
from services.launcher.metrics import LOST_LIMIT_FRAMES, TrialMetrics
from services.runtime.config import replace
from services.runtime.modelfile import sha256_of

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_OUT = ROOT / "runs" / "benchmark"
QUICK_OUT = ROOT / "runs" / "benchmark-quick"

LEVELS: dict[str, dict[str, dict[str, object]]] = {
    "L0": {},
    "L1": {"diver": {"forward_speed_m_s": (0.65, 0.775), "lateral_speed_max_m_s": 0.35, "vertical_speed_max_m_s": 0.35,
                     "segment_s": (2.5, 5.0), "turn_rate_max_rad_s": 0.35}},
    "L2": {"water": {"current_max_m_s": (0.5, 0.5, 0.05), "current_variation_m_s": 0.2, "current_period_s": 7.0,
                     "wave_amplitude_m": 0.64, "wave_period_s": 6.7}},
    "L3": {"swimmer": {"buoyancy_coef": 0.975}},
    "L4": {"camera": {"turbidity": 0.6}, "oracle": {"miss_rate_scale": 3.0}},
    "L5": {"swimmer": {"transport_delay_s": 0.5}, "oracle": {"latency_frames": 1}},
}
"""PLAN.md section 3's ladder: per level, WorldParams group -> field -> the level's value (L0: the defaults)."""
LEVELS["L6"] = {g: {k: v for lv in ("L1", "L2", "L3", "L4", "L5") for k, v in LEVELS[lv].get(g, {}).items()}
                for g in ("diver", "water", "swimmer", "camera", "oracle")}
LEVEL_NAMES = {"L0": "nominal", "L1": "diver speed and manoeuvre", "L2": "water: current, gusts, waves",
               "L3": "buoyancy offset", "L4": "turbidity and detector misses", "L5": "actuation delay",
               "L6": "all of them"}
BATCHED_UNSUPPORTED: dict[str, str] = {}
"""Level -> why the batched engine cannot run it (then it runs in-process). Empty: see the module docstring."""
QUICK_LEVELS = ("L0", "L6")
PID_ARM = "PID"
ARMS = (PID_ARM, *(f"DQN H={h}" for h in PAPER_HISTORIES))
ARM_FLAGS = {"PID": PID_ARM, **{f"H{h}": f"DQN H={h}" for h in PAPER_HISTORIES}}
"""--arms values -> arm names."""
SEED0 = 20_900
"""Trial i of every arm runs seed SEED0 + i (common random numbers): the plan's pilot class (section 6)."""
AXES = ("yaw", "pitch")
DEFAULT_CHUNK = 64


# -- levels ---------------------------------------------------------------------------------------------

def level_world(level: str, base=None):
    """The WorldParams of a ladder level: ``base`` (default WorldParams()) with the level's overrides."""
    from sim.core import WorldParams

    world = base or WorldParams()
    groups = {g: replace(getattr(world, g), **fields) for g, fields in LEVELS[level].items() if fields}
    return dataclasses.replace(world, **groups)


def level_sim_flags(level: str) -> list[str]:
    """The level as the sim service's argument tokens (a tuple field: its values as separate tokens); on the
    bus each token is one ``--extra sim:TOKEN``."""
    out: list[str] = []
    for fields in LEVELS[level].values():
        for name, value in fields.items():
            out += ["--" + name.replace("_", "-"), *(str(v) for v in (value if isinstance(value, tuple) else (value,)))]
    return out


def engine_for_level(level: str, engine: str) -> tuple[str, str | None]:
    """(engine, reason) the level runs on: the batched engine unless it cannot (then inprocess and why)."""
    if engine == "batched" and level in BATCHED_UNSUPPORTED:
        return "inprocess", BATCHED_UNSUPPORTED[level]
    return engine, None


# -- trials that go on after a loss ----------------------------------------------------------------------

def _episode_totals(episodes: list[dict]) -> dict:
    """A trial's reward figures from its episodes' summaries (TrialMetrics.summary / BatchMetrics.summary):
    immediate reward = the visible frames' mean over the whole trial, cumulative = the sum."""
    visible = sum(int(e["visible_frames"]) for e in episodes)
    out = {"visible_frames": visible}
    for axis in AXES:
        out[f"immediate_reward_{axis}"] = (sum(e[f"immediate_reward_{axis}"] * e["visible_frames"] for e in episodes)
                                           / visible if visible else 0.0)
        out[f"cumulative_reward_{axis}"] = float(sum(e[f"cumulative_reward_{axis}"] for e in episodes))
    return out


def trial_record(seed: int, lost: np.ndarray, episodes: list[dict], wall_s: float, lost_limit: int) -> dict:
    """One trial's figures: loss events per threshold (loss_events.py), resets, lost runs, rewards."""
    runs = le.lost_runs(lost, lost_limit)
    by_t = le.loss_events_by_threshold(lost, le.THRESHOLDS, lost_limit)
    first_reset = next((s for s, n in runs if n > lost_limit), None)
    return {"seed": int(seed), "frames": int(len(lost)), "lost_frames": int(np.sum(lost)),
            "resets": sum(1 for _, n in runs if n > lost_limit),
            "tracking_length": int(first_reset if first_reset is not None else len(lost)),
            "tracking_censored": first_reset is None,
            "loss_events": {str(t): {"events": e.events, "exposure_frames": e.exposure_frames,
                                     "time_to_first_loss": e.time_to_first_loss, "censored": e.censored}
                            for t, e in by_t.items()},
            "lost_runs": [[int(s), int(n)] for s, n in runs], **_episode_totals(episodes), "wall_s": float(wall_s)}


def _batched_chunk(policy, history, seeds, frames, mode, pid, world, lost_limit) -> list[dict]:
    from research.engine.control import BatchControl, ControlConfig
    from research.engine.evaluate import padded, trial_config
    from research.engine.twin import BatchedWorld

    t0 = time.perf_counter()
    per_trial = isinstance(pid, (list, tuple))
    pids = list(pid) if per_trial else [pid] * len(seeds)
    configs = [trial_config(history, s, mode, p, "random", world) for s, p in zip(seeds, pids)]
    configs = [dataclasses.replace(c, lost_limit_frames=lost_limit) for c in configs]
    n = len(seeds)
    twin = BatchedWorld(n, seeds, [c.world for c in configs], "random")
    control = BatchControl(ControlConfig.from_stack(configs[0]), seeds, policy,
                           pid_configs=[c.pid for c in configs] if per_trial else None)
    lost = np.zeros((frames, n), bool)
    episodes: list[list[dict]] = [[] for _ in range(n)]
    for k in range(frames):
        obs = twin.observe()
        out = control.step(padded(twin.detect(obs.view)), twin.utime, -obs.position_m[:, 2])
        lost[k] = out.target_lost
        for episode in control.episodes:
            episodes[episode.pop("env")].append(episode)
        control.episodes.clear()
        twin.step(np.column_stack([out.speed, np.zeros(n), out.pitch, out.yaw, out.heave]))
        if out.lost_now.any():  # --on-lost reset: the scenario restarts, the controllers carry on
            rows = np.flatnonzero(out.lost_now)
            twin.reset(out.reset_seeds[rows], rows)
    wall = (time.perf_counter() - t0) / n
    return [trial_record(s, lost[:, i], episodes[i] + [control.metrics.summary(i)], wall, lost_limit)
            for i, s in enumerate(seeds)]


def batched_continuing_trials(policy, history: int, seeds, frames: int, mode: str = "rl_only", world=None, pid=None,
                              lost_limit: int = LOST_LIMIT_FRAMES, chunk: int = DEFAULT_CHUNK) -> list[dict]:
    """One trial per seed on the batched engine, each running all ``frames`` with the scenario reset after
    every loss beyond recovery; ``policy``: a checkpoint path or anything with q_values (None in pid_only);
    ``pid``: the PID gains (None: configured; the seed is the trial's), or a list of one PidConfig per seed
    differing in the yaw / pitch gains only (a gain search's candidates, side by side in one batch)."""
    import torch

    from research.engine.evaluate import check_supported, load_policy

    check_supported(mode, world)
    agent = load_policy(policy, history) if mode != "pid_only" else None
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        seeds = [int(s) for s in seeds]
        if isinstance(pid, (list, tuple)) and len(pid) != len(seeds):
            raise ValueError(f"{len(pid)} PID configs for {len(seeds)} seeds")
        return [r for i in range(0, len(seeds), chunk)
                for r in _batched_chunk(agent, history, seeds[i:i + chunk], frames, mode,
                                        pid[i:i + chunk] if isinstance(pid, (list, tuple)) else pid, world, lost_limit)]
    finally:
        torch.set_num_threads(threads)


def inprocess_continuing_trials(policy, history: int, seeds, frames: int, mode: str = "rl_only", world=None, pid=None,
                                lost_limit: int = LOST_LIMIT_FRAMES) -> list[dict]:
    """The same trials on the in-process PyBullet stack (InProcessStack), one after another; after a loss
    beyond recovery SimCore.reset with the restart seed and fresh episode metrics, as vector_train does."""
    import torch

    from research.engine.evaluate import load_policy, trial_config
    from research.harness.inprocess import InProcessStack
    from services.dqn.core import DqnCore

    agent = load_policy(policy, history) if mode != "pid_only" else None
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    records = []
    try:
        for seed in (int(s) for s in seeds):
            t0 = time.perf_counter()
            cfg = dataclasses.replace(trial_config(history, seed, mode, pid, "random", world), lost_limit_frames=lost_limit)
            stack = InProcessStack(cfg, dqn_core=DqnCore(cfg.controller, cfg.dqn, cfg.reward, agent) if agent else None)
            lost, episodes, resets = np.zeros(frames, bool), [], 0
            try:
                for k in range(frames):
                    stack.step()
                    lost[k] = stack.metrics.lost_run > 0
                    if lost_beyond_recovery_now(stack.metrics):
                        episodes.append(stack.metrics.summary())
                        stack.sim.reset(reset_seed(seed, resets))
                        resets += 1
                        stack.metrics = TrialMetrics(lost_limit_frames=lost_limit)
                episodes.append(stack.metrics.summary())
            finally:
                stack.close()
            records.append(trial_record(seed, lost, episodes, time.perf_counter() - t0, lost_limit))
    finally:
        torch.set_num_threads(threads)
    return records


def arm_spec(arm: str) -> tuple[str, int, Path | None]:
    """(mux mode, history, policy file) of an arm."""
    if arm == PID_ARM:
        return "pid_only", 20, None
    history = int(arm.split("=")[1])
    return "rl_only", history, shipped_policy(history)


def run_arm(out: Path, level: str, arm: str, engine: str, seeds: list[int], frames: int, chunk: int) -> tuple[list[dict], bool]:
    """An arm's trials at a level, from OUT/<level>/<arm>/trials.json when an earlier run made the same ones."""
    mode, history, policy = arm_spec(arm)
    if policy is not None and not policy.is_file():
        raise FileNotFoundError(f"no shipped policy {policy}")
    key = {"engine": engine, "level": level, "overrides": json.loads(json.dumps(LEVELS[level])), "frames": frames,
           "seeds": seeds, "mode": mode, "history": history, "policy_sha256": sha256_of(policy) if policy else None,
           "pid": "configured", "lost_limit": LOST_LIMIT_FRAMES}
    path = out / level / arm.replace(" ", "_").replace("=", "") / "trials.json"
    if path.is_file():
        saved = json.loads(path.read_text())
        if saved.get("key") == key:
            return saved["trials"], True
    world = level_world(level)
    if engine == "batched":
        records = batched_continuing_trials(policy, history, seeds, frames, mode, world, chunk=chunk)
    else:
        records = inprocess_continuing_trials(policy, history, seeds, frames, mode, world)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": key, "trials": records}))
    return records, False


# -- statistics -------------------------------------------------------------------------------------------

def jsonable(x):
    """x with inf as "inf" / "-inf" and nan as None (strict JSON)."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return x


def arm_rates(records: list[dict]) -> dict:
    """Per threshold: pooled events, exposure [h], rate [1/h], exact CI and one-sided upper bound."""
    out = {}
    for t in le.THRESHOLDS:
        events = sum(r["loss_events"][str(t)]["events"] for r in records)
        hours = sum(r["loss_events"][str(t)]["exposure_frames"] for r in records) / le.FRAMES_PER_HOUR
        rate = le.poisson_rate(events, hours)
        out[str(t)] = {"events": events, "exposure_hours": hours, "rate": rate.rate, "ci95": list(rate.ci),
                       "upper95": rate.upper_one_sided}
    return out


def _counts(records, t) -> list[tuple[int, float]]:
    return [(r["loss_events"][str(t)]["events"], r["loss_events"][str(t)]["exposure_frames"] / le.FRAMES_PER_HOUR)
            for r in records]


def compare(dqn: list[dict], pid: list[dict], resamples: int) -> dict:
    """DQN vs PID at one level: rate ratio per threshold (two-level bootstrap with one cluster per arm, so
    over trials only; the cluster-robust Wald CI beside it), log-rank of time to first loss at 250 and 20,
    the immediate reward difference per axis."""
    out: dict = {"ratio": {}, "logrank": {}, "reward_difference": {}}
    for t in le.THRESHOLDS:
        test, ref = [_counts(dqn, t)], [_counts(pid, t)]
        boot = le.rate_ratio_bootstrap(test, ref, resamples=resamples)
        wald = le.rate_ratio_wald(test, ref)
        pid_events = sum(e for e, _ in ref[0])
        out["ratio"][str(t)] = {"ratio": boot.ratio, "ci95": list(boot.ci), "p_bootstrap": boot.p_value,
                                "undefined_resamples": boot.undefined, "wald_ci95": list(wald[1]),
                                "pid_events": pid_events, "dqn_events": sum(e for e, _ in test[0]), "tested": pid_events >= 5}
    for t in (250, 20):
        times = [[r["loss_events"][str(t)]["time_to_first_loss"] for r in rs] for rs in (dqn, pid)]
        seen = [[not r["loss_events"][str(t)]["censored"] for r in rs] for rs in (dqn, pid)]
        if not any(seen[0]) and not any(seen[1]):
            out["logrank"][str(t)] = None  # no first loss in either arm: nothing to test
            continue
        lr = le.logrank(times[0], seen[0], times[1], seen[1])
        out["logrank"][str(t)] = {"observed_dqn": lr.observed_a, "expected_dqn": lr.expected_a, "statistic": lr.statistic,
                                  "p_value": lr.p_value}
    for axis in AXES:
        key = f"immediate_reward_{axis}"
        diff, ci = le.clustered_mean_difference([[r[key] for r in dqn]], [[r[key] for r in pid]], resamples=resamples)
        out["reward_difference"][axis] = {"difference": diff, "ci95": list(ci)}
    return out


def arm_rewards(records: list[dict], resamples: int) -> dict:
    out = {}
    for axis in AXES:
        values = [r[f"immediate_reward_{axis}"] for r in records]
        out[axis] = {"mean": float(np.mean(values)), "ci95": list(bootstrap_ci(values, resamples=resamples))}
    return out


def level_figures(results: dict[str, list[dict]], resamples: int) -> dict:
    arms = {arm: {"trials": len(rs), "frames": sum(r["frames"] for r in rs), "resets": sum(r["resets"] for r in rs),
                  "rates": arm_rates(rs), "reward": arm_rewards(rs, resamples),
                  "tracking_length_mean": float(np.mean([r["tracking_length"] for r in rs])),
                  "tracking_censored": sum(r["tracking_censored"] for r in rs)} for arm, rs in results.items()}
    comparisons = {arm: compare(rs, results[PID_ARM], resamples) for arm, rs in results.items()
                   if arm != PID_ARM and PID_ARM in results}
    return {"arms": arms, "comparisons": comparisons}


# -- report -------------------------------------------------------------------------------------------------

def _num(x, digits=2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.{digits}f}"


def rate_text(r: dict) -> str:
    if r["events"] == 0:
        return f"0 (< {r['upper95']:.1f}) [{r['exposure_hours']:.2f} h]"
    return f"{r['rate']:.1f} [{r['ci95'][0]:.1f}, {r['ci95'][1]:.1f}] ({r['events']} in {r['exposure_hours']:.2f} h)"


def level_section(level: str, engine: str, reason: str | None, fig: dict) -> list[str]:
    lines = [f"### {level}: {LEVEL_NAMES[level]}", "",
             f"Overrides: `{' '.join(level_sim_flags(level)) or 'none (the defaults)'}`; engine: {engine}"
             + (f" ({reason})" if reason else "") + ".", "",
             "| arm | trials x frames | resets | events/h at 20 | at 100 | at 250 | yaw immediate | pitch immediate |",
             "|---|---|---|---|---|---|---|---|"]
    for arm, a in fig["arms"].items():
        rw = a["reward"]
        lines.append(f"| {arm} | {a['trials']} x {a['frames'] // max(1, a['trials'])} | {a['resets']} | "
                     + " | ".join(rate_text(a["rates"][str(t)]) for t in le.THRESHOLDS) + " | "
                     + " | ".join(f"{rw[x]['mean']:.3f} [{rw[x]['ci95'][0]:.3f}, {rw[x]['ci95'][1]:.3f}]" for x in AXES) + " |")
    if fig["comparisons"]:
        lines += ["", "| DQN vs PID | RR at 20 [95% CI] | RR at 100 | RR at 250 (Wald CI) | log-rank 250: O/E, p | "
                  "log-rank 20: O/E, p | yaw reward DQN - PID | pitch |", "|---|---|---|---|---|---|---|---|"]
        for arm, c in fig["comparisons"].items():
            cells = []
            for t in le.THRESHOLDS:
                r = c["ratio"][str(t)]
                if r["pid_events"] == 0 and r["dqn_events"] == 0:
                    cells.append("no events")
                    continue
                cell = f"{_num(r['ratio'])} [{_num(r['ci95'][0])}, {_num(r['ci95'][1])}]"
                if t == 250:
                    cell += f" ({_num(r['wald_ci95'][0])}, {_num(r['wald_ci95'][1])})"
                cells.append(cell + ("" if r["tested"] else " ¹"))
            for t in ("250", "20"):
                lr = c["logrank"][t]
                cells.append("no losses" if lr is None else
                             f"{lr['observed_dqn']}/{lr['expected_dqn']:.1f}, p {_num(lr['p_value'], 3)}")
            for axis in AXES:
                d = c["reward_difference"][axis]
                cells.append(f"{d['difference']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]")
            lines.append(f"| {arm} | " + " | ".join(cells) + " |")
    return lines + [""]


def plot_rates(figures: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = list(figures)
    arms = list(next(iter(figures.values()))["arms"])
    fig, axes = plt.subplots(1, len(le.THRESHOLDS), figsize=(5.2 * len(le.THRESHOLDS), 3.8))
    width = 0.8 / len(arms)
    for ax, t in zip(axes, le.THRESHOLDS):
        for j, arm in enumerate(arms):
            x = np.arange(len(levels)) + (j - (len(arms) - 1) / 2) * width
            rs = [figures[lv]["arms"][arm]["rates"][str(t)] for lv in levels]
            rate = np.array([r["rate"] for r in rs])
            lo = np.array([r["ci95"][0] for r in rs])
            hi = np.array([r["ci95"][1] if r["events"] else r["upper95"] for r in rs])
            ax.bar(x, rate, width, yerr=[rate - lo, hi - rate], capsize=2, label=arm, color=f"C{j}",
                   error_kw={"ecolor": f"C{j}"})
        ax.set_xticks(range(len(levels)), levels)
        ax.set_title(f"loss events per hour, lost > {t} frames (95% CI;\n0 events: one-sided upper bound)", fontsize=9)
        ax.set_ylabel("events / h")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_rewards(figures: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = list(figures)
    arms = list(next(iter(figures.values()))["arms"])
    fig, axes = plt.subplots(1, len(AXES), figsize=(6 * len(AXES), 3.8))
    width = 0.8 / len(arms)
    for ax, axis in zip(axes, AXES):
        for j, arm in enumerate(arms):
            x = np.arange(len(levels)) + (j - (len(arms) - 1) / 2) * width
            rw = [figures[lv]["arms"][arm]["reward"][axis] for lv in levels]
            m = np.array([r["mean"] for r in rw])
            ax.errorbar(x, m, yerr=[m - np.array([r["ci95"][0] for r in rw]), np.array([r["ci95"][1] for r in rw]) - m],
                        fmt="o", capsize=2, label=arm, color=f"C{j}")
        ax.set_xticks(range(len(levels)), levels)
        ax.set_title(f"{axis} immediate reward average (visible frames; 95% bootstrap CI)", fontsize=9)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def report(ns, figures: dict, engines: dict, wall: float, ran: int, reused: int) -> str:
    seeds = f"{ns.seed0}-{ns.seed0 + ns.trials - 1}"
    lines = [f"# Benchmark ladder: {'quick (CI) look' if ns.quick else 'pilot-like look'}", "",
             f"- command: `python -m research.studies.experiments benchmark {' '.join(ns.argv)}`",
             f"- wall time: {wall:.0f} s; arm x level runs made now: {ran}, reused from an earlier run: {reused}", "",
             "**Not the plan's confirmatory run** (results/benchmark/PLAN.md). What differs from the plan:",
             "",
             "- DQN arms: the *shipped* policies (services/dqn/policies, one training seed per H), greedy; not the "
             "plan's K >= 5 policies trained to plateau (section 8);",
             "- PID arm: the configured gains (services/pid/core.py PidConfig defaults); the plan's equal-tuning "
             "search (section 7) is not run here;",
             f"- engine: the batched engine (research.engine.evaluate; in-process where a level says so), not the bus "
             f"stack; {ns.trials} trials x {ns.frames} frames per arm and level (the plan: 45,000 frames, n from the "
             f"pilot), seeds {seeds} (the plan's pilot class, s mod 1000 in 900-999; trial i has the same seed in "
             "every arm);",
             "- the rate ratios' CIs: two-level bootstrap, but each DQN arm has one training seed and the PID one gain "
             f"set, so they cover the trials only, not the training seed ({ns.resamples} resamples, seed 0); beside "
             "RR at 250 the cluster-robust Wald CI (trials as clusters). Nothing is Bonferroni-adjusted, nothing is "
             "a decision of section 9.",
             "",
             "Loss events (PLAN.md section 4, research/studies/loss_events.py): a lost run longer than L frames, "
             "counted on its (L+1)-th frame; the scenario is reset when a run passes "
             f"{LOST_LIMIT_FRAMES} frames and the trial goes on. Rates: pooled events per hour of exposure with the "
             "exact (Garwood) 95% CI; with 0 events `0 (< u)` gives the one-sided 95% upper bound. ¹: the PID arm "
             "has fewer than 5 events at that threshold: the plan tests no ratio there (both rates are the result). "
             "Log-rank: time to first loss, DQN's observed / expected first losses and the two-sided p (secondary). "
             "Immediate reward: mean per trial over its visible frames, arm mean with a 95% bootstrap CI; the "
             "difference DQN - PID with its bootstrap CI. Resets: losses beyond recovery (= events at 250).", ""]
    for level, fig in figures.items():
        lines += level_section(level, *engines[level], fig)
    qualifying = [lv for lv, f in figures.items() if PID_ARM in f["arms"] and f["arms"][PID_ARM]["rates"]["250"]["rate"] >= 6]
    lines += ["Levels where the PID's 250-frame rate here is at least 6 per hour (the plan's qualifying rule, which "
              "the plan applies to its pilot with the tuned gains, not to this look): "
              + (", ".join(qualifying) or "none") + ".", "", "![rates](rates.png)", "", "![reward](reward.png)", ""]
    return "\n".join(lines)


# -- command -----------------------------------------------------------------------------------------------

def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m research.studies.experiments benchmark",
                                description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--quick", action="store_true",
                   help=f"CI size: levels {' '.join(QUICK_LEVELS)}, 3 trials of 800 frames, 2,000 resamples")
    p.add_argument("--levels", nargs="+", choices=list(LEVELS), default=None, help="ladder levels (default: all)")
    p.add_argument("--arms", nargs="+", choices=list(ARM_FLAGS), default=None,
                   help="arms: PID and DQN H = 5, 10, 20, 30 (default: all; PID, the reference, always runs)")
    p.add_argument("--trials", type=int, default=None, help="trials per arm and level (default 10, quick 3)")
    p.add_argument("--frames", type=int, default=None, help="frames per trial (default 45,000, quick 800)")
    p.add_argument("--seed0", type=int, default=SEED0, help="trial i's seed is SEED0 + i")
    p.add_argument("--engine", choices=("batched", "inprocess"), default="batched",
                   help="batched (levels it cannot run go in-process) or inprocess for all")
    p.add_argument("--resamples", type=int, default=None, help="bootstrap resamples (default 10,000, quick 2,000)")
    p.add_argument("--chunk", type=int, default=DEFAULT_CHUNK, help="trials stepped side by side (batched)")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default runs/benchmark, with --quick runs/benchmark-quick)")
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ns = parser().parse_args(argv)
    ns.argv = argv
    ns.levels = ns.levels or list(QUICK_LEVELS if ns.quick else LEVELS)
    ns.arms = [ARM_FLAGS[a] for a in ns.arms] if ns.arms else list(ARMS)
    if PID_ARM not in ns.arms:
        ns.arms.insert(0, PID_ARM)
    ns.trials = ns.trials or (3 if ns.quick else 10)
    ns.frames = ns.frames or (800 if ns.quick else 45_000)
    ns.resamples = ns.resamples or (2_000 if ns.quick else 10_000)
    out = ns.out or (QUICK_OUT if ns.quick else DEFAULT_OUT)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    seeds = list(range(ns.seed0, ns.seed0 + ns.trials))
    engines = {lv: engine_for_level(lv, ns.engine) for lv in ns.levels}
    figures, ran, reused = {}, 0, 0
    for level in ns.levels:
        results = {}
        for arm in ns.arms:
            t = time.perf_counter()
            results[arm], was_reused = run_arm(out, level, arm, engines[level][0], seeds, ns.frames, ns.chunk)
            ran, reused = ran + (not was_reused), reused + was_reused
            print(f"benchmark: {level} {arm}: {'reused' if was_reused else f'{time.perf_counter() - t:.1f} s'}", flush=True)
        figures[level] = level_figures(results, ns.resamples)
    wall = time.perf_counter() - t0
    (out / "benchmark.json").write_text(json.dumps(jsonable(
        {"levels": LEVELS, "engines": {lv: {"engine": e, "reason": r} for lv, (e, r) in engines.items()},
         "arms": ns.arms, "trials": ns.trials, "frames": ns.frames, "seeds": seeds, "resamples": ns.resamples,
         "figures": figures}), indent=1, allow_nan=False))
    plot_rates(figures, out / "rates.png")
    plot_rewards(figures, out / "reward.png")
    (out / "report.md").write_text(report(ns, figures, engines, wall, ran, reused))
    print(f"benchmark: {out / 'report.md'} ({wall:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
