"""Study 2 as an experiment (results/study2/PLAN.md): does the DQN, learning online on a changed robot, get better
than the same policy frozen? Per condition (research/engine/model_changes.py):

- learning chains c = 0..K-1: T trials in sequence, RL alone, each from the previous trial's weights, learning
  seed c, trial t on scenario seed CHAIN_SEED0 + t (the same in every chain); on the batched trainer (BatchedStacks
  with one env: the in-process trainer's transitions and weights, tests/research/engine/test_train.py, also under
  the changed models);
- after each trial a frozen snapshot, and the starting policy (t = 0, the frozen control), evaluated greedily on
  the held-out trials HELD_OUT_SEED0 + j, all snapshots side by side in one batch;
- the tuned PID (the PID service's default gains) and a PID re-tuned on the changed model (research.studies.pid_tune
  --model-change, the benchmark's search and budget) on the same held-out trials.

    .venv/bin/python -m research.studies.study2 --out results/study2/experiment
    .venv/bin/python -m research.studies.study2 --quick          # toy sizes, into runs/study2-quick

The adaptation curve, per snapshot t: the chains' mean primary endpoint minus the frozen policy's, with a 95% t
interval over chains (df K - 1). Writes OUT/study2.json (every trial record) and OUT/report.md; a chain trial or
snapshot already on disk is reused (an interrupted run resumes).
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from research import loss_events as le
from research.engine.model_changes import MODEL_CHANGES, changed_world
from research.engine.trials import batched_continuing_trials
from research.harness.bus import rel
from research.statistics import t_interval
from research.studies.benchmark import selected_policy
from services.dqn.config import PAPER_BEST_HISTORY
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import param
from services.runtime.modelfile import sha256_of
from services.runtime.provenance import read_json

ROOT = Path(__file__).resolve().parents[2]
POLICY_SET = ROOT / "research" / "policies" / "h20"
HISTORY = PAPER_BEST_HISTORY
CHAIN_SEED0 = 31_000
"""Chain trial t runs scenario seed CHAIN_SEED0 + t (PLAN.md section 4: the training class, s mod 1000 < 500)."""
HELD_OUT_SEED0 = 31_500
"""Held-out trial j runs seed HELD_OUT_SEED0 + j (s mod 1000 in 500-799): never a chain's."""


@dataclass(frozen=True)
class Study2Config:
    chains: int = param(10, "independent learning chains per condition [count] (PLAN.md, 2026-12-25)")
    trials: int = param(5, "chain trials in sequence, each from the previous one's weights [count]")
    trial_frames: int = param(45_000, "frames of one chain trial (30 min at 25 Hz) [frames]")
    held_out_trials: int = param(10, "greedy held-out trials per snapshot and reference [count]")
    held_out_frames: int = param(9_000, "frames of one held-out trial [frames]")
    learning_rate: float = param(1e-5, "Adam step size of the online learning: the paper's (PLAN.md, 2026-12-25, "
                                       "unless its learning-rate pilot says otherwise) [-]")
    carry_replay: bool = param(True, "the replay goes on from trial to trial within a chain, as a robot that keeps "
                                     "learning would (PLAN.md, 2026-12-25); False: empty at every trial (the first "
                                     "design)")
    gamma: float = param(0.95, "discount: the policy set's (results/plateau_screen: g0.95-r2000) [-]")
    replay_size: int = param(2_000, "replay capacity: the policy set's (g0.95-r2000) [transitions]")
    retune_budget_frames: int = param(12_450_000, "frames of the PID re-tuning on the changed model: B_PID of "
                                                  "results/pid_tune (= B_DQN) [frames]")


QUICK = Study2Config(chains=2, trials=2, trial_frames=300, held_out_trials=2, held_out_frames=300, retune_budget_frames=0)
"""--quick: every arm at toy size (the re-tuning as pid_tune --quick)."""


def chain_stack(change: str, chain: int, t: int, cfg: Study2Config):
    """(ControllerConfig, StackConfig) of chain trial t: the DQN alone, learning with learning seed ``chain``, on
    scenario seed CHAIN_SEED0 + t and the changed robot."""
    from research.dqn.vector_train import stack_config
    from services.dqn.agent import DqnConfig
    from services.dqn.config import ROBOT_DQN_DEFAULTS
    from services.dqn.core import ControllerConfig
    from services.mux.core import MuxConfig
    from services.pid.core import PidConfig
    from sim.diver import DEFAULT_SCENARIO

    controller = ControllerConfig(history=HISTORY, training=True, stage=3)
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_rate": cfg.learning_rate, "gamma": cfg.gamma,
                       "replay_size": cfg.replay_size, "seed": chain})
    config = stack_config(controller, dqn, MuxConfig(mode="rl_only"), PidConfig(), DEFAULT_SCENARIO, CHAIN_SEED0 + t)
    return controller, dataclasses.replace(config, world=changed_world(config.world, change))


def chain_trial(start: Path, out: Path, change: str, chain: int, t: int, cfg: Study2Config) -> dict:
    """One chain trial: the DQN alone learning online from ``start`` on the changed robot; saves out/policy.pt and
    returns its record (on-policy losses and rewards, epsilon, this trial's updates). A record on disk is reused
    when it was made from the same start (sha256) with the same settings; otherwise the trial runs again."""
    import torch

    from research.dqn.vector_train import BatchedStacks, agent_for
    from services.dqn.core import policy_meta

    record_path = out / "trial.json"
    key = {"start_sha256": sha256_of(start), "learning": learning_settings(cfg)}
    if record_path.is_file() and (out / "policy.pt").is_file():
        record = json.loads(record_path.read_text())
        if {k: record.get(k) for k in key} == key:  # reused only from the same start and settings
            return record
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    controller, config = chain_stack(change, chain, t, cfg)
    agent = agent_for(controller, config.dqn, start)
    epsilon0, updates0 = agent.epsilon(), agent.updates
    vec = BatchedStacks([config], agent)
    lost = np.zeros(cfg.trial_frames, bool)
    t0 = time.perf_counter()
    while vec.frames < cfg.trial_frames:
        vec.step()
        lost[vec.frames - 1] = vec.last_lost[0]
    stage = {"frames": vec.frames, "wall_s": round(time.perf_counter() - t0, 1), "updates": agent.updates - updates0}
    agent.save(out / "policy.pt", include_replay=cfg.carry_replay, meta=policy_meta(controller))
    episodes = vec.episodes + [{"stack": 0, **vec.control.metrics.summary(0)}]
    visible = sum(e["visible_frames"] for e in episodes)
    record = {"change": change, "chain": chain, "trial": t, "seed": CHAIN_SEED0 + t, "start": rel(start), **key,
              "epsilon_start": epsilon0, "epsilon_end": agent.epsilon(), **stage,
              "resets": len(vec.episodes),
              "loss_events": {str(k): e.events for k, e in le.loss_events_by_threshold(lost, le.THRESHOLDS).items()},
              **{f"immediate_reward_{a}": (sum(e[f"immediate_reward_{a}"] * e["visible_frames"] for e in episodes)
                                           / visible if visible else 0.0) for a in ("yaw", "pitch")}}
    record_path.write_text(json.dumps(record, indent=1))
    return record


def learning_settings(cfg: Study2Config) -> dict:
    """The fields of ``cfg`` a chain trial depends on."""
    return {k: getattr(cfg, k) for k in ("trial_frames", "learning_rate", "gamma", "replay_size", "carry_replay")}


BUS_CHECK = ((0, 0), (0, 1))
"""(chain, trial) of each condition repeated on the bus (PLAN.md section 7), each from the engine trial's start."""


def bus_check(change: str, out: Path, cfg: Study2Config) -> list[dict]:
    """BUS_CHECK's chain trials as whole stacks on the bus (services.launcher in a private network namespace, the
    DQN service learning online with the chain's settings), each from the same start as its engine trial; per
    trial the bus's and the engine's on-policy figures side by side."""
    from research.engine.model_changes import launcher_flags
    from research.harness.bus import run_trial

    rows = []
    for chain, t in BUS_CHECK:
        engine = out / f"chain{chain}" / f"trial{t}"
        record = json.loads((engine / "trial.json").read_text())
        start = ROOT / record["start"]
        dqn = {"--learning-rate": cfg.learning_rate, "--gamma": cfg.gamma, "--replay-size": cfg.replay_size,
               "--seed": chain}
        trial_dir = out / "bus_check" / f"chain{chain}-trial{t}"
        args = ["--mode", "rl_only", "--history", str(HISTORY), "--policy", rel(start), "--training", "true",
                "--save-policy", rel(trial_dir / "policy.pt"), "--frames", str(cfg.trial_frames),
                "--seed", str(CHAIN_SEED0 + t), "--on-lost", "reset", *launcher_flags(change),
                *[x for k, v in dqn.items() for x in ("--extra", f"dqn:{k}", "--extra", f"dqn:{v}")]]
        summary = run_trial(trial_dir, args)
        m = summary["metrics"]
        rows.append({"chain": chain, "trial": t, "start_sha256": sha256_of(start),
                     "bus": {"frames": m["frames"], "resets": len(summary["scenario_resets_at_frames"]),
                             "reward": (m["immediate_reward_yaw"] + m["immediate_reward_pitch"]) / 2},
                     "engine": {"frames": record["frames"], "resets": record["resets"], "reward": reward(record)}})
    return rows


def held_out_seeds(cfg: Study2Config) -> list[int]:
    return [HELD_OUT_SEED0 + j for j in range(cfg.held_out_trials)]


def snapshot_records(policies: list[Path], change: str, cfg: Study2Config) -> list[list[dict]]:
    """Each policy greedy on the held-out trials on the changed robot, all side by side in one batch."""
    from sim.core import WorldParams

    seeds = held_out_seeds(cfg)
    records = batched_continuing_trials([p for p in policies for _ in seeds], HISTORY, seeds * len(policies),
                                        cfg.held_out_frames, world=changed_world(WorldParams(), change))
    return [records[k * len(seeds):(k + 1) * len(seeds)] for k in range(len(policies))]


def records_per_change(policy: Path, changes: list[str], cfg: Study2Config) -> list[list[dict]]:
    """One policy greedy on the held-out trials on each changed robot, all side by side in one batch."""
    from sim.core import WorldParams

    seeds = held_out_seeds(cfg)
    worlds = [changed_world(WorldParams(), c) for c in changes for _ in seeds]
    records = batched_continuing_trials(policy, HISTORY, seeds * len(changes), cfg.held_out_frames, world=worlds)
    return [records[k * len(seeds):(k + 1) * len(seeds)] for k in range(len(changes))]


def pid_records(gains: list[dict | None], change: str, cfg: Study2Config) -> list[list[dict]]:
    """Each PID (six rate gains; None: the service's default, the tuned gains) on the held-out trials."""
    from services.pid.core import PidConfig
    from services.runtime.config import replace
    from sim.core import WorldParams

    seeds = held_out_seeds(cfg)
    pids = [replace(PidConfig(), **(g or {})) for g in gains for _ in seeds]
    records = batched_continuing_trials(None, HISTORY, seeds * len(gains), cfg.held_out_frames, mode="pid_only",
                                        world=changed_world(WorldParams(), change), pid=pids)
    return [records[k * len(seeds):(k + 1) * len(seeds)] for k in range(len(gains))]


def retuned_gains(change: str, out: Path, cfg: Study2Config) -> dict:
    """research.studies.pid_tune on the changed robot (its report in out/), run unless out/ holds a search on the
    same robot and budget; the chosen gains."""
    from research.studies import pid_tune

    best, search = out / "best.json", out / "search.json.gz"
    made = read_json(search) if search.is_file() and best.is_file() else {}
    same = made.get("model_change") == change and (
        made.get("budget_source") == "--quick" if cfg.retune_budget_frames == 0
        else made.get("budget_frames") == cfg.retune_budget_frames)
    if not same:
        budget = ["--quick"] if cfg.retune_budget_frames == 0 else ["--budget-frames", str(cfg.retune_budget_frames)]
        if pid_tune.main([*budget, "--model-change", change, "--out", str(out)]) != 0:
            raise RuntimeError(f"the PID re-tuning on {change} failed")
    return json.loads(best.read_text())


def reward(record: dict) -> float:
    """The primary endpoint of one trial: (yaw + pitch immediate reward) / 2 over its visible frames."""
    return (record["immediate_reward_yaw"] + record["immediate_reward_pitch"]) / 2


def endpoint(records: list[dict]) -> dict:
    """A snapshot's or reference's figures over its held-out trials: the mean primary endpoint (with a bootstrap
    interval over trials) and the pooled loss-event rates per hour (Garwood intervals)."""
    from research.statistics import bootstrap_ci

    values = [reward(r) for r in records]
    out = {"reward": float(np.mean(values)), "reward_ci95": list(bootstrap_ci(values)) if len(values) > 1 else None}
    for k in le.THRESHOLDS:
        events = sum(r["loss_events"][str(k)]["events"] for r in records)
        hours = sum(r["loss_events"][str(k)]["exposure_frames"] for r in records) / le.FRAMES_PER_HOUR
        rate = le.poisson_rate(events, hours)
        out[f"loss_{k}"] = {"events": events, "per_hour": rate.rate, "ci95": list(rate.ci), "hours": hours}
    return out


def adaptation(chain_values: list[list[float]], frozen: float) -> list[dict]:
    """Per snapshot t (0: the start): the chains' mean minus the frozen policy's value, with its t interval."""
    curve = []
    for t in range(len(chain_values[0])):
        mean, low, high = t_interval([c[t] - frozen for c in chain_values])
        curve.append({"t": t, "difference": mean, "ci95": [low, high]})
    return curve


def how_fast(curve: list[dict]) -> int | None:
    """The plan's 'how fast': the first t from which every later snapshot's interval lies above 0 (None: never)."""
    for t in range(1, len(curve)):
        if all(c["ci95"][0] > 0 for c in curve[t:]):
            return t
    return None


def run_condition(change: str, start: Path, out: Path, cfg: Study2Config) -> dict:
    chains = [[chain_trial(start if t == 0 else out / f"chain{c}" / f"trial{t - 1}" / "policy.pt",
                           out / f"chain{c}" / f"trial{t}", change, c, t, cfg) for t in range(cfg.trials)]
              for c in range(cfg.chains)]
    snapshots = [start] + [out / f"chain{c}" / f"trial{t}" / "policy.pt" for c in range(cfg.chains)
                           for t in range(cfg.trials)]
    cache = out / "held_out.json"
    retuned = retuned_gains(change, out / "pid_retune", cfg)
    key = {"snapshots_sha256": [sha256_of(p) for p in snapshots], "held_out_seeds": held_out_seeds(cfg),
           "held_out_frames": cfg.held_out_frames, "pid_retuned_gains": retuned}
    held = json.loads(cache.read_text()) if cache.is_file() else {}
    if held.get("key") != key:  # evaluated anew whenever a policy, the trials or the re-tuned gains changed
        t0 = time.perf_counter()
        records = snapshot_records(snapshots, change, cfg)
        tuned, re = pid_records([None, retuned], change, cfg)
        held = {"key": key, "frozen": records[0], "snapshots": [records[1 + c * cfg.trials:1 + (c + 1) * cfg.trials]
                                                    for c in range(cfg.chains)],
                "pid_tuned": tuned, "pid_retuned": re, "pid_retuned_gains": retuned,
                "wall_s": round(time.perf_counter() - t0, 1)}
        cache.write_text(json.dumps(held))
    frozen = endpoint(held["frozen"])
    per_chain = [[frozen] + [endpoint(r) for r in chain] for chain in held["snapshots"]]
    curve = adaptation([[e["reward"] for e in chain] for chain in per_chain], frozen["reward"])
    loss_curve = adaptation([[e["loss_250"]["per_hour"] for e in chain] for chain in per_chain],
                            frozen["loss_250"]["per_hour"])
    last = curve[-1]
    return {"change": change, "overrides": {k: list(v) if isinstance(v, tuple) else v
                                            for k, v in MODEL_CHANGES[change].items()},
            "chains": chains, "frozen": frozen, "snapshots": per_chain, "adaptation": curve,
            "adaptation_loss_250_per_hour": loss_curve,
            "shown": bool(last["ci95"][0] > 0), "first_t_above_zero": how_fast(curve),
            "pid_tuned": endpoint(held["pid_tuned"]), "pid_retuned": endpoint(held["pid_retuned"]),
            "pid_retuned_gains": held["pid_retuned_gains"], "held_out_wall_s": held["wall_s"]}


def fmt_ci(x: float, ci, digits: int = 3) -> str:
    return f"{x:.{digits}f} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else f"{x:.{digits}f}"


def report(results: dict, cfg: Study2Config, start: Path, cmd: str, wall_s: float) -> str:
    lines = ["# Study 2: does the DQN adapt online to a changed robot? (results/study2/PLAN.md)", "",
             f"- command: `{cmd}`; {wall_s:.0f} s wall",
             f"- starting policy (the frozen control): `{rel(start)}` (sha256 {sha256_of(start)[:16]}...), the benchmark's "
             "selected DQN H = 20 policy",
             f"- {cfg.chains} learning chains per condition x {cfg.trials} trials of {cfg.trial_frames:,} frames, RL "
             f"alone, learning online (lr {cfg.learning_rate:g}, gamma {cfg.gamma}, replay {cfg.replay_size:,} "
             f"{'carried from trial to trial' if cfg.carry_replay else 'empty at every trial'}, "
             f"learning seed = chain), trial t on scenario seed {CHAIN_SEED0} + t in every chain; a lost target "
             "resets the scenario and the trial goes on",
             f"- held-out: {cfg.held_out_trials} greedy trials of {cfg.held_out_frames:,} frames, seeds "
             f"{HELD_OUT_SEED0} + j, the same for every snapshot, the frozen policy and both PIDs; on the batched "
             "engine, the changed robot",
             "- primary endpoint: (yaw + pitch) / 2 immediate reward over a trial's visible frames, the mean over the "
             "held-out trials; adaptation = the chains' mean minus the frozen policy's, 95% t interval over chains",
             "- the tuned PID (the PID service's default gains, tuned on the nominal robot) and the re-tuned PID run on "
             "the changed robot, as every arm here",
             ("- the bus repetitions of chain trials (PLAN.md section 7): in each condition's section" if any(
                 "bus_check" in r for r in results.values()) else
              "- not run: the bus repetitions of chain trials (PLAN.md section 7; `--bus-check`)")
             + "; the engine's equality under both changed robots is tests/research/engine/test_train.py and "
             "tests/research/studies/test_study2.py. A trial that fails stops the command; run again, "
             "it resumes from the trials on disk and reruns that one on the same seed (section 8)",
             ""]
    for change, r in results.items():
        lines += [f"## {change} ({r['overrides']})", "",
                  "| snapshot t | learning DQN reward (mean of chains) | minus frozen [95% t CI] | 250-frame losses/h "
                  "(mean of chains) | minus frozen [95% t CI] |", "|---|---|---|---|---|"]
        for t, (a, b) in enumerate(zip(r["adaptation"], r["adaptation_loss_250_per_hour"])):
            mean_reward = np.mean([chain[t]["reward"] for chain in r["snapshots"]])
            mean_loss = np.mean([chain[t]["loss_250"]["per_hour"] for chain in r["snapshots"]])
            lines.append(f"| {t} | {mean_reward:.4f} | {fmt_ci(a['difference'], a['ci95'], 4)} | {mean_loss:.2f} | "
                         f"{fmt_ci(b['difference'], b['ci95'], 2)} |")
        lines += ["", "| reference (held-out trials) | reward [bootstrap CI] | 250-frame losses/h [Garwood CI] | "
                      "100-frame | 20-frame |", "|---|---|---|---|---|"]
        for name, e in (("frozen DQN (control)", r["frozen"]), ("tuned PID", r["pid_tuned"]),
                        ("re-tuned PID", r["pid_retuned"])):
            lines.append(f"| {name} | {fmt_ci(e['reward'], e['reward_ci95'], 4)} | "
                         f"{fmt_ci(e['loss_250']['per_hour'], e['loss_250']['ci95'], 2)} | "
                         f"{e['loss_100']['per_hour']:.2f} | {e['loss_20']['per_hour']:.2f} |")
        lines += ["", f"Re-tuned gains: {r['pid_retuned_gains']} (report in pid_retune/).", "",
                  "Chain trials themselves (on-policy, exploring; mean over chains):", "",
                  "| trial | reward | resets | 250-frame losses | epsilon (start-end, all chains) | updates | wall s |",
                  "|---|---|---|---|---|---|---|"]
        for t in range(cfg.trials):
            xs = [chain[t] for chain in r["chains"]]
            eps = sorted({f"{x['epsilon_start']:.3f}-{x['epsilon_end']:.3f}" for x in xs})
            lines.append(f"| {t + 1} | {np.mean([reward(x) for x in xs]):.4f} | {np.mean([x['resets'] for x in xs]):.1f} | "
                         f"{np.mean([x['loss_events']['250'] for x in xs]):.1f} | {', '.join(eps)} | "
                         f"{np.mean([x['updates'] for x in xs]):,.0f} | {np.mean([x['wall_s'] for x in xs]):.0f} |")
        if "bus_check" in r:
            lines += ["", "The same chain trials on the bus (whole stacks, the DQN service learning online; PLAN.md "
                          "section 7), each from its engine trial's start:", "",
                      "| chain | trial | bus reward | engine reward | bus resets | engine resets |", "|---|---|---|---|---|---|"]
            lines += [f"| {b['chain']} | {b['trial'] + 1} | {b['bus']['reward']:.4f} | {b['engine']['reward']:.4f} | "
                      f"{b['bus']['resets']} | {b['engine']['resets']} |" for b in r["bus_check"]]
        verdict = ("**Adaptation shown**: the last snapshot's interval lies above 0" if r["shown"] else
                   "**Adaptation not shown**: the last snapshot's interval does not lie above 0")
        below = [c["t"] for c in r["adaptation"][1:] if c["ci95"][1] < 0]
        if below:
            verdict += (f"; the learning DQN is **worse** than the frozen policy where the interval lies below 0 "
                        f"(t = {', '.join(map(str, below))})")
        fast = (f"; every snapshot from t = {r['first_t_above_zero']} on lies above 0" if r["first_t_above_zero"]
                else "")
        lines += ["", verdict + fast + ".", ""]
    lines.append("![study 2](study2.png)")
    return "\n".join(lines) + "\n"


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 3.6), squeeze=False)
    for ax, (change, r) in zip(axes[0], results.items()):
        ts = [c["t"] for c in r["adaptation"]]
        d = np.array([c["difference"] for c in r["adaptation"]])
        lo, hi = (np.array([c["ci95"][k] for c in r["adaptation"]]) for k in (0, 1))
        ax.plot(ts, d, marker="o", label="learning DQN - frozen")
        ax.fill_between(ts, lo, hi, alpha=0.25)
        refs = {name: r[name]["reward"] - r["frozen"]["reward"] for name in ("pid_tuned", "pid_retuned")}
        for (name, ref), style in zip(refs.items(), ("--", ":")):
            ax.axhline(ref, ls=style, color="grey", label=name.replace("_", " ") + " - frozen")
        span = [min(lo.min(), *refs.values()), max(hi.max(), *refs.values())]
        pad = 0.05 * (span[1] - span[0] or 1.0)
        ax.set_ylim(span[0] - pad, span[1] + pad)  # the references' lines inside the axes too
        ax.axhline(0.0, color="black", lw=0.8)
        ax.set(title=change, xlabel="snapshot t (trials learned)", ylabel="held-out reward difference")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m research.studies.study2", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=None, help="default runs/study2 (with --quick runs/study2-quick)")
    p.add_argument("--conditions", nargs="+", choices=tuple(MODEL_CHANGES), default=list(MODEL_CHANGES))
    p.add_argument("--quick", action="store_true", help="toy sizes (QUICK), for CI")
    p.add_argument("--bus-check", action="store_true",
                   help="also repeat BUS_CHECK's chain trials on the bus (PLAN.md section 7; whole stacks, each in a "
                        "private network namespace) and report them beside the engine's")
    ns = p.parse_args(argv)
    cfg = QUICK if ns.quick else Study2Config()
    out = ns.out or ROOT / "runs" / ("study2-quick" if ns.quick else "study2")
    try:
        start, _seed = selected_policy(POLICY_SET)
    except (OSError, ValueError, KeyError) as exc:
        print(f"study2: no starting policy in {rel(POLICY_SET)}: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    results = {change: run_condition(change, start, out / change, cfg) for change in ns.conditions}
    for change in ns.conditions if ns.bus_check else ():
        results[change]["bus_check"] = bus_check(change, out / change, cfg)
    cmd = "python -m research.studies.study2 " + " ".join(sys.argv[1:] if argv is None else argv)
    out.mkdir(parents=True, exist_ok=True)
    (out / "study2.json").write_text(json.dumps({"config": dataclasses.asdict(cfg), "start": rel(start),
                                                 "start_sha256": sha256_of(start), "results": results}, indent=1))
    plot(results, out / "study2.png")
    (out / "report.md").write_text(report(results, cfg, start, cmd, time.perf_counter() - t0))
    print(f"study2: report {rel(out / 'report.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "study2"))
