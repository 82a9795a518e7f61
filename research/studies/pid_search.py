"""A recorded search of the yaw/pitch PID gains, as the paper searched its gains ("a list of gains,
conducting a discrete search"), on training seeds that the evaluation never uses:

    python -m research.studies.pid_search --frames 3000 --seeds 1000 1001 1002 --hydro coupled \\
        --out results/pid_search                 # the recorded search (the table reads its best.json)
    python -m research.studies.pid_search --quick  # CI size, into runs/pid_search-quick

What it runs and writes, in detail: research/README.md (pid_search).
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

from research.gains import pre_search_pid
from research.harness.inprocess import InProcessStack, StackConfig
from research.jobs import BACKENDS, BackendError, open_pool
from services.mux.core import MuxConfig
from services.pid.core import PidConfig
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.progress import progress_bar
from sim.core import SimConfig, WorldParams
from sim.params import HYDRO_MODELS, SwimmerParams

GRID = {"yaw_kp": (0.3, 0.6, 1.0, 1.5, 2.0, 3.0), "yaw_kd": (0.0, 0.08, 0.2, 0.4),
        "pitch_kp": (0.3, 0.6, 1.0, 1.5), "pitch_kd": (0.0, 0.08, 0.2, 0.4)}
"""The candidate gains [rad/s per unit x_c or y_c, and per unit/s]; the configured defaults are in it.
A first grid (yaw_kp to 1.5, both kd to 0.2) put the best yaw_kp and both kd on its edge, so the grid
was widened there; the chosen gains should lie inside it (the report says where they fall)."""


QUICK_FRAMES, QUICK_SEEDS = 100, [1000]


def quick_grid() -> dict[str, tuple]:
    """The CI grid: per gain the pre-search configured value and its neighbour above in GRID (16 candidates)."""
    default = pre_search_pid()
    grid = {}
    for k, values in GRID.items():
        i = values.index(getattr(default, k))
        grid[k] = values[i:i + 2] if i + 1 < len(values) else values[i - 1:i + 1]
    return grid


def evaluate(job: tuple[dict, int, int, str]) -> dict:
    gains, seed, frames, hydro = job
    world = WorldParams(sim=SimConfig(scenario="random", seed=seed), swimmer=SwimmerParams(hydro=hydro))
    stack = InProcessStack(StackConfig(world=world, pid=dataclasses.replace(PidConfig(), **gains),
                                       mux=MuxConfig(mode="pid_only")))
    summary = stack.run(frames)
    stack.close()
    return {**gains, "seed": seed, "tracking_length": summary["tracking_length"],
            "immediate_reward_yaw": summary["immediate_reward_yaw"],
            "immediate_reward_pitch": summary["immediate_reward_pitch"]}


def rank(rows: list[dict], grid: dict = GRID) -> list[dict]:
    """Mean over seeds per candidate, best first: tracking length, then immediate reward yaw + pitch."""
    by_gains: dict[tuple, list[dict]] = {}
    for row in rows:
        by_gains.setdefault(tuple(row[k] for k in grid), []).append(row)
    table = []
    for key, runs in by_gains.items():
        table.append({**dict(zip(grid, key)), "seeds": len(runs),
                      "tracking_length": float(np.mean([r["tracking_length"] for r in runs])),
                      "immediate_reward": float(np.mean([r["immediate_reward_yaw"] + r["immediate_reward_pitch"]
                                                         for r in runs]))})
    return sorted(table, key=lambda r: (-r["tracking_length"], -r["immediate_reward"]))


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m research.studies.pid_search", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--frames", type=int, default=3000, help="frame limit per run")
    p.add_argument("--seeds", type=int, nargs="+", default=[1000, 1001, 1002], help="training seeds")
    p.add_argument("--hydro", default=SwimmerParams.hydro, choices=HYDRO_MODELS, help="simulator hydrodynamics")
    p.add_argument("--workers", type=int, default=2, help="processes (or local Ray CPUs)")
    p.add_argument("--backend", default="local", choices=BACKENDS, help="local processes, or Ray tasks")
    p.add_argument("--ray-address", default=None, help="Ray cluster to join; not given: a local Ray")
    p.add_argument("--quick", action="store_true",
                   help=f"CI size: 16 candidates around the configured gains, seed {QUICK_SEEDS[0]}, {QUICK_FRAMES} frames")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default: runs/pid_search, with --quick runs/pid_search-quick; "
                        "the recorded search: --out results/pid_search)")
    ns = p.parse_args(argv)
    grid = quick_grid() if ns.quick else GRID
    if ns.quick:
        ns.frames, ns.seeds = QUICK_FRAMES, QUICK_SEEDS
    if ns.out is None:
        ns.out = Path("runs/pid_search-quick" if ns.quick else "runs/pid_search")
    ns.out.mkdir(parents=True, exist_ok=True)
    candidates = [dict(zip(grid, values)) for values in itertools.product(*grid.values())]
    jobs = [(c, s, ns.frames, ns.hydro) for c in candidates for s in ns.seeds]
    t0 = time.perf_counter()
    try:
        pool = open_pool(ns.backend, ns.workers, ns.ray_address, processes=True)
    except BackendError as exc:
        print(f"pid_search: {exc}", file=sys.stderr)
        return 2
    futures = [pool.submit(evaluate, job) for job in jobs]
    rows = []
    with progress_bar(len(jobs), "gain search", "run") as bar:
        for future in futures:
            rows.append(future.result())
            bar.update()
    pool.shutdown()
    wall = time.perf_counter() - t0
    with open(ns.out / "search.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    ranked = rank(rows, grid)
    best = {k: ranked[0][k] for k in grid}
    (ns.out / "best.json").write_text(json.dumps(best, indent=2) + "\n")
    default = {k: getattr(pre_search_pid(), k) for k in grid}
    default_row = next(r for r in ranked if all(r[k] == default[k] for k in grid))
    cmd = (f"python -m research.studies.pid_search --frames {ns.frames} --seeds {' '.join(map(str, ns.seeds))} "
           f"--hydro {ns.hydro} --workers {ns.workers}" + (" --quick" if ns.quick else "") + f" --out {ns.out}")
    lines = ["# PID gain search", "", f"- command: `{cmd}`", f"- wall time: {wall:.0f} s, {len(jobs)} runs "
             f"({len(candidates)} candidates x {len(ns.seeds)} training seeds)",
             "- grid: " + "; ".join(f"{k} {list(v)}" for k, v in grid.items()),
             "- objective: mean tracking length, then mean immediate reward (yaw + pitch)",
             f"- chosen: {best}" + "".join(f"; {k} on the grid's edge" for k in grid
                                             if best[k] in (grid[k][0], grid[k][-1])),
             f"- the configured defaults {default} rank "
             f"{ranked.index(default_row) + 1} of {len(ranked)}", "", "## Top 10", "",
             "| rank | " + " | ".join(grid) + " | tracking length | immediate reward yaw + pitch |",
             "|---" * (len(grid) + 3) + "|"]
    for i, r in enumerate(ranked[:10]):
        lines.append(f"| {i + 1} | " + " | ".join(str(r[k]) for k in grid)
                     + f" | {r['tracking_length']:.0f} | {r['immediate_reward']:.3f} |")
    (ns.out / "report.md").write_text("\n".join(lines) + "\n\n![search](search.png)\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.scatter([r["tracking_length"] for r in ranked], [r["immediate_reward"] for r in ranked], s=12)
    ax.scatter([ranked[0]["tracking_length"]], [ranked[0]["immediate_reward"]], color="red", label="chosen")
    ax.scatter([default_row["tracking_length"]], [default_row["immediate_reward"]], color="k", marker="x",
               label="configured defaults")
    ax.set(xlabel="mean tracking length [frames]", ylabel="mean immediate reward, yaw + pitch",
           title=f"PID gain search, {ns.hydro} model, seeds {ns.seeds}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(ns.out / "search.png", dpi=100)
    plt.close(fig)
    print(json.dumps({"best": best, "wall_s": wall, "runs": len(jobs)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "pid_search"))
