"""The run's report: summary.md (the resolved settings first) and summary.png."""
from __future__ import annotations

import json
import os
from pathlib import Path

from services.launcher.metrics import HIST_EDGES, TrialMetrics
from services.runtime.channels import BLOCK_FRAMES
from services.tools.from_rosbag import bag_line

MUX_SOURCES = {"dqn": "the DQN drove", "pid": "the PID drove (pid_only, or the outer region in shared mode)",
               "spiral": "the spiral search, looking for a lost target", "random": "the shield's random "
               "exploration in the outer region (shared mode)", "stop": "no command: stale inputs or a safety stop"}
"""What each mux source in the report means."""


def cpu_report(marks: list[tuple[float, dict[str, float]]]) -> dict | None:
    """CPU seconds each process spent between two marks (the first simulated frame and the end), the
    cores they kept busy on average, and the machine's cores: whether the CPU set the pace."""
    if len(marks) < 2:
        return None
    (t_start, start), (t_end, end) = marks[0], marks[-1]
    wall_s = t_end - t_start
    per_process = {name: round(cpu - start.get(name, 0.0), 3) for name, cpu in end.items()}
    total = sum(per_process.values())
    return {"wall_s": round(wall_s, 3), "cpu_s": per_process, "total_cpu_s": round(total, 3),
            "cores_busy": round(total / wall_s, 3) if wall_s > 0 else None, "cores": os.cpu_count()}


def rate_text(summary: dict) -> str:
    """The simulator's frames per second, from the first frame and with the stack's start ('' without
    simulated frames: a dry run's rates are its own)."""
    if summary.get("dry_run") or not summary.get("frames_simulated"):
        return ""
    running = summary.get("frames_per_s_running")
    return ((f"{running:.0f} frames/s from the first frame, " if running else "")
            + f"{summary['frames_per_s']:.0f} frames/s with the stack's start")


def write_report(report_dir: Path, summary: dict, metrics: TrialMetrics) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    (report_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    cfg = summary["config"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    blocks = np.asarray(metrics.block_means).reshape(-1, 2)
    frames_at = (np.arange(len(blocks)) + 0.5) * BLOCK_FRAMES
    for column, label in ((0, "yaw (x) term"), (1, "pitch (y) term")):
        axes[0].plot(frames_at, blocks[:, column], marker="." if len(blocks) < 20 else None, label=label)
    axes[0].set(title=f"reward term, mean per {BLOCK_FRAMES} frames (lost: 0)", xlabel="frame",
                ylabel="reward term [0..1]", ylim=(0, 1.05))
    axes[0].legend()
    share = summary["metrics"]["mux_share"]
    axes[1].bar(list(share), [100 * v for v in share.values()])
    axes[1].set(title="who drove: share of frames per mux source", ylabel="% of frames")
    axes[2].stairs(metrics.target_x_hist, HIST_EDGES, fill=True)
    axes[2].set(title="target x_c while visible", xlabel="x_c (-1 left edge, +1 right edge)", ylabel="frames")
    where = (f"{cfg.get('scenario', 'robot')} scenario, seed {cfg['seed']}, {cfg.get('hydro', '')} model, "
             if cfg["target"] == "sim" else f"robot{' dry run' if cfg.get('replay') else ''}, ")
    fig.suptitle(f"aquatrack run: {where}{cfg['mode']} mode, {cfg['backend']} detector, DQN learning "
                 f"{'on' if cfg['dqn_learning'] else 'off'}; policy {cfg['policy']}", fontsize=10)
    fig.text(0.5, 0.01, "mux sources: " + "; ".join(f"{k}: {v}" for k, v in MUX_SOURCES.items() if k in share),
             ha="center", fontsize=7, wrap=True)
    fig.tight_layout(rect=(0, 0.05, 1, 0.95))
    fig.savefig(report_dir / "summary.png", dpi=100)
    plt.close(fig)
    m = summary["metrics"]
    lines = ["# aquatrack run", "", "| setting | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in cfg.items() if v not in (None, [], "")]
    rate = rate_text(summary)
    lines += ["", f"- command: `{summary['command']}`",
              f"- wall time: {summary['wall_s']:.1f} s" + (f" ({rate})" if rate else ""),
              f"- frames: {m['frames']} (tracking length {m['tracking_length']}, "
              f"lost beyond recovery: {m['lost_beyond_recovery']})",
              f"- cumulative reward: yaw {m['cumulative_reward_yaw']:.1f}, pitch {m['cumulative_reward_pitch']:.1f}",
              f"- immediate reward average: yaw {m['immediate_reward_yaw']:.3f}, pitch {m['immediate_reward_pitch']:.3f}",
              "- mux share: " + ", ".join(f"{k} {v:.1%} ({MUX_SOURCES.get(k, k)})" for k, v in m["mux_share"].items()),
              f"- restarts: {summary['restarts']}" + (f" (after a silent heartbeat, by the watchdog: "
                                                       f"{summary['watchdog_restarts']})"
                                                       if summary.get("watchdog_restarts") else ""),
              *([f"- messages never seen (gaps in frame_seq, per service and input channel): "
                 f"{summary['missed_messages']}"] if summary.get("missed_messages") else []),
              *([f"- CPU from the first frame to the end: {summary['cpu']['cores_busy']} of "
                 f"{summary['cpu']['cores']} cores busy on average; seconds by process: "
                 + ", ".join(f"{k} {v:.2f}" for k, v in sorted(summary["cpu"]["cpu_s"].items(), key=lambda kv: -kv[1]))]
                if summary.get("cpu") else []),
              "", "![summary](summary.png)", ""]
    if summary.get("stopped_early"):
        lines.insert(lines.index("| setting | value |") - 1,
                     f"- **stopped early** ({summary['stopped_early']}): the figures cover the frames run until then")
    dry = summary.get("dry_run")
    if dry:
        latency = dry["frame_to_cmd_latency_ms_median"]
        lines[-3:-3] = ["", "## Dry run (open loop)", "",
                        "The recorded frames came as recorded: the commands moved nothing, so the reward above is "
                        "the recorded run's, not this stack's result.", "",
                        f"- frames: {dry['frames_played']} played of {dry['frames_in_log']} in the log, "
                        f"{dry['frames_unanswered']} without a ROBOT_CMD; {dry['frames_per_s']:.1f} frames/s "
                        f"(x{dry['real_time_factor']:.1f} real time)",
                        *([f"- **damaged log**: {dry['log_damage']}"] if dry["log_damage"] else []),
                        *([f"- from the {bag_line(dry['ros2_bag'])}"] if dry.get("ros2_bag") else []),
                        f"- ROBOT_CMD: {dry['robot_cmd_count']} commands, {dry['robot_cmd_hz']:.1f} Hz",
                        f"- frame -> ROBOT_CMD latency: median {latency:.1f} ms, p99 "
                        f"{dry['frame_to_cmd_latency_ms_p99']:.1f} ms" if latency is not None else
                        "- frame -> ROBOT_CMD latency: no command matched a frame",
                        "- mux reasons: " + ", ".join(f"{r} ({n})" for r, n in dry["mux_reasons"].items())]
    (report_dir / "summary.md").write_text("\n".join(lines))
