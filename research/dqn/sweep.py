"""A sweep of the DQN's settings on the vectorised trainer, with Ray Tune and Optuna as its searcher.

    .venv/bin/python -m research.dqn.sweep --out runs/sweep --samples 24 [--ray-address ADDR]

Each trial trains the curriculum (research.dqn.vector_train) with one setting of step size, gamma,
history size, trunk width and learning every k frames, and reports the greedy validation tracking
length (seeds 800+) twice: after shared control (stage 2) and after the DQN alone (stage 3), so ASHA
stops poor trials after their first report. Optuna's TPE proposes the settings from the finished ones.
Writes OUT/report.md (every trial's settings and figures, sorted, the best settings), OUT/trials.csv
and OUT/sweep.png (tracking length against step size, one colour per history size); trial folders under
OUT/trials/, Ray Tune's state under OUT/tune/. Needs ``pip install -e '.[cluster]'``.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

from research.jobs import BackendError, init_ray
from services.dqn.config import PAPER_HISTORIES
from services.runtime.channels import TRIAL_FRAMES
from services.runtime.cli import OneLineParser, run_tool

SPACE = {
    "learning_rate": ("loguniform", 1e-5, 1e-3),
    "gamma": ("choice", [0.9, 0.95, 0.99]),
    "history": ("choice", list(PAPER_HISTORIES)),
    "trunk_width": ("choice", [64, 128, 256]),
    "train_every": ("choice", [1, 2, 4]),
}
"""The swept settings: the step size, discount, history size H, width of the two trunk layers, and
env frames between gradient steps."""
METRIC = "validation_tracking_length"


def trainable(config: dict) -> None:
    """One trial: the curriculum with ``config``'s settings, reported after stages 2 and 3."""
    from ray import tune

    from research.dqn.vector_train import VALIDATION_SEED0, TrainerConfig, train
    from research.engine.evaluate import trials

    cfg = TrainerConfig(history=config["history"], learning_rate=config["learning_rate"], gamma=config["gamma"],
                        hidden_sizes=(config["trunk_width"],) * 2, train_every=config["train_every"],
                        seed=config["seed"], envs=config["envs"], stage1_frames=config["stage1_frames"],
                        pretrain_steps=config["pretrain_steps"], stage2_frames=config["stage2_frames"],
                        stage3_frames=config["stage3_frames"])
    out = Path(config["out"]) / "trials" / tune.get_context().get_trial_id()
    for stage in (2, 3):
        train(cfg, out, last_stage=stage)
        seeds = range(VALIDATION_SEED0, VALIDATION_SEED0 + config["validation_trials"])
        summaries = trials(config.get("engine", "batched"), out / f"stage{stage}.pt", cfg.history, seeds,
                           config["validation_frames"])
        tune.report({METRIC: float(np.mean([s["tracking_length"] for s in summaries])), "stage": stage,
                     "immediate_reward_yaw": float(np.mean([s["immediate_reward_yaw"] for s in summaries]))})


def write_report(out: Path, rows: list[dict], argv: list[str], wall_s: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(SPACE)
    rows = sorted(rows, key=lambda r: -(r[METRIC] if r[METRIC] is not None else -1))
    with open(out / "trials.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["trial", *keys, "stage_reached", METRIC, "stopped_early"])
        writer.writeheader()
        writer.writerows(rows)
    lines = [f"# DQN settings sweep: {len(rows)} trials (Ray Tune, Optuna TPE, ASHA)", "",
             f"- command: `python -m research.dqn.sweep {' '.join(argv)}`", f"- wall time {wall_s:.0f} s",
             "- metric: mean greedy validation tracking length (seeds 800+), reported after stage 2 and stage 3; "
             "ASHA stopped the trials marked 'stopped' after their stage-2 report", "",
             "| trial | " + " | ".join(keys) + " | stage reached | tracking length [frames] |",
             "|---" * (len(keys) + 3) + "|"]
    for r in rows:
        lr = f"{r['learning_rate']:.2e}"
        cells = [lr, *(str(r[k]) for k in keys[1:])]
        metric = "" if r[METRIC] is None else f"{r[METRIC]:.0f}"
        lines.append(f"| {r['trial']} | " + " | ".join(cells) + f" | {r['stage_reached']}"
                     + (" (stopped)" if r["stopped_early"] else "") + f" | {metric} |")
    best = rows[0] if rows else None
    if best is not None:
        lines += ["", "Best settings: " + ", ".join(f"{k} {best[k]}" for k in keys) + f" ({best[METRIC]:.0f} frames)."]
    lines += ["", "![sweep](sweep.png)", ""]
    (out / "report.md").write_text("\n".join(lines))
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for h in sorted({r["history"] for r in rows}):
        sel = [r for r in rows if r["history"] == h and r[METRIC] is not None]
        ax.scatter([r["learning_rate"] for r in sel], [r[METRIC] for r in sel], label=f"H = {h}")
    ax.set(xscale="log", xlabel="step size", ylabel="validation tracking length [frames]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "sweep.png", dpi=100)
    plt.close(fig)


MINIMAL_ARGS = ["--out", "runs/sweep"]
"""The fewest arguments the parser takes (tests)."""
ENGINES = ("batched", "inprocess", "bus")
"""research.engine.evaluate.ENGINES (not imported here: this module starts without torch)."""
VALIDATION_ENGINES = ("batched", "inprocess")


def parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m research.dqn.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--samples", type=int, default=24, help="trials")
    p.add_argument("--workers", type=int, default=2, help="trials at once (one CPU each)")
    p.add_argument("--ray-address", default=None, help="Ray cluster to join; not given: a local Ray")
    p.add_argument("--seed", type=int, default=0, help="training seed of every trial and of the searcher")
    p.add_argument("--envs", type=int, default=8)
    p.add_argument("--stage1-frames", type=int, default=6000)
    p.add_argument("--pretrain-steps", type=int, default=8000)
    p.add_argument("--stage2-frames", type=int, default=30000)
    p.add_argument("--stage3-frames", type=int, default=60000)
    p.add_argument("--validation-trials", type=int, default=3)
    p.add_argument("--validation-frames", type=int, default=TRIAL_FRAMES)
    p.add_argument("--engine", default="batched", choices=ENGINES,
                   help="where the validation trials run: batched (research.engine.evaluate, the same summaries as "
                        "inprocess, faster) or inprocess; bus is refused (the validation is in-process)")
    return p


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ns = parser().parse_args(argv)
    if ns.engine not in VALIDATION_ENGINES:
        print(f"sweep: --engine {ns.engine}: the validation runs batched or inprocess, not on the bus "
              "(bus trials of a policy: research.studies.experiments)", file=sys.stderr)
        return 2
    try:
        ray = init_ray(ns.ray_address, ns.workers)
        from ray import tune
        from ray.tune.schedulers import ASHAScheduler
        from ray.tune.search.optuna import OptunaSearch
    except (BackendError, ImportError) as exc:
        print(f"sweep: {exc if isinstance(exc, BackendError) else 'needs ray[tune] and optuna'}: "
              "pip install -e '.[cluster]'", file=sys.stderr)
        return 2
    ns.out = ns.out.resolve()
    ns.out.mkdir(parents=True, exist_ok=True)
    fixed = {k: getattr(ns, k) for k in ("seed", "envs", "stage1_frames", "pretrain_steps", "stage2_frames",
                                         "stage3_frames", "validation_trials", "validation_frames", "engine")}
    space = {k: (tune.loguniform(v[1], v[2]) if v[0] == "loguniform" else tune.choice(v[1])) for k, v in SPACE.items()}
    t0 = time.perf_counter()
    tuner = tune.Tuner(
        tune.with_resources(trainable, {"cpu": 1}),
        param_space={**space, **fixed, "out": str(ns.out)},
        tune_config=tune.TuneConfig(metric=METRIC, mode="max", num_samples=ns.samples,
                                    max_concurrent_trials=ns.workers, search_alg=OptunaSearch(seed=ns.seed),
                                    scheduler=ASHAScheduler(max_t=2, grace_period=1, reduction_factor=2)),
        run_config=tune.RunConfig(storage_path=str(ns.out / "tune"), name="sweep", verbose=0))
    results = tuner.fit()
    rows = []
    for i, result in enumerate(results):
        c, m = result.config, result.metrics or {}
        rows.append({"trial": i, **{k: c[k] for k in SPACE}, "stage_reached": m.get("stage"),
                     METRIC: m.get(METRIC), "stopped_early": m.get("stage") == 2})
    ray.shutdown()
    write_report(ns.out, rows, argv, time.perf_counter() - t0)
    print(json.dumps({"trials": len(rows), "best": rows and max(rows, key=lambda r: r[METRIC] or -1)}, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "sweep"))
