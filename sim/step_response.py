"""Applies a constant or step command for N seconds, headless, and writes the state trajectory (CSV),
the resolved physical parameters (JSON) and a plot (PNG): the paper's delay figure.

    python -m sim.step_response --yaw-rate-rad-s 0.3 --pitch-rate-rad-s 0.2 --speed-m-s 0.5 \
        --step-at-s 1.0 --duration-s 8 --out runs/step
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from pathlib import Path

import numpy as np

from services.runtime.config import add_config_args, config_from_args
from sim.params import SwimmerParams, WaterParams
from sim.swimmer import SwimmerSim

COLUMNS = ("t_s", "x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad", "vx_m_s", "vy_m_s", "vz_m_s",
           "wx_rad_s", "wy_rad_s", "wz_rad_s", "depth_m", "cmd_speed_m_s", "cmd_pitch_rate_rad_s",
           "cmd_yaw_rate_rad_s")


def run(params: SwimmerParams, water: WaterParams, speed: float, pitch: float, yaw: float, step_at_s: float,
        duration_s: float, physics_rate_hz: float = 100.0) -> tuple[list[tuple], float]:
    sim = SwimmerSim(params, water, physics_rate_hz=physics_rate_hz, control_rate_hz=physics_rate_hz)
    rows = []
    commanded = False
    onset = float("nan")
    while sim.t_s < duration_s - 1e-9:
        if not commanded and sim.t_s >= step_at_s - 1e-9:
            sim.set_command(speed_m_s=speed, pitch_rate_rad_s=pitch, yaw_rate_rad_s=yaw)
            commanded = True
        sim.step_physics()
        s = sim.state()
        w = s.angular_velocity_body_rad_s
        if commanded and np.isnan(onset) and (abs(w[1]) > 1e-9 or abs(w[2]) > 1e-9 or
                                              abs(s.linear_velocity_m_s).max() > 1e-9):
            onset = sim.t_s - sim.dt_s - step_at_s
        cmd = sim.command
        rows.append((s.t_s, *s.position_m, *s.rpy_rad, *s.linear_velocity_m_s, *w, s.depth_m, cmd[0], cmd[2], cmd[3]))
    sim.close()
    return rows, onset


def plot(rows: list[tuple], onset_s: float, step_at_s: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = np.array(rows)
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    axes[0].plot(a[:, 0], a[:, 16], "k--", label="yaw rate command")
    axes[0].plot(a[:, 0], -a[:, 12], label="yaw rate (positive right)")
    axes[0].set_ylabel("rad/s")
    axes[1].plot(a[:, 0], a[:, 15], "k--", label="pitch rate command")
    axes[1].plot(a[:, 0], a[:, 11], label="pitch rate (positive nose down)")
    axes[1].set_ylabel("rad/s")
    axes[2].plot(a[:, 0], a[:, 14], "k--", label="speed command")
    axes[2].plot(a[:, 0], np.linalg.norm(a[:, 7:10], axis=1), label="speed")
    axes[2].set_ylabel("m/s")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.axvline(step_at_s, color="grey", lw=0.8)
        if np.isfinite(onset_s):
            ax.axvline(step_at_s + onset_s, color="red", lw=0.8, ls=":")
        ax.legend(loc="lower right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"step response: onset {onset_s * 1000:.0f} ms after the command")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.step_response", description=__doc__.split("\n")[0])
    parser.add_argument("--speed-m-s", type=float, default=0.0, help="forward speed command [m/s]")
    parser.add_argument("--pitch-rate-rad-s", type=float, default=0.0, help="pitch rate command [rad/s]")
    parser.add_argument("--yaw-rate-rad-s", type=float, default=0.3, help="yaw rate command [rad/s]")
    parser.add_argument("--step-at-s", type=float, default=1.0, help="time of the step; 0 for a constant command [s]")
    parser.add_argument("--duration-s", type=float, default=6.0, help="simulated time [s]")
    parser.add_argument("--physics-rate-hz", type=float, default=100.0, help="physics rate [Hz]")
    parser.add_argument("--out", type=Path, default=Path("runs/step_response"), help="output folder")
    add_config_args(parser, SwimmerParams)
    add_config_args(parser, WaterParams)
    ns = parser.parse_args(argv)
    params, water = config_from_args(SwimmerParams, ns), config_from_args(WaterParams, ns)
    rows, onset = run(params, water, ns.speed_m_s, ns.pitch_rate_rad_s, ns.yaw_rate_rad_s, ns.step_at_s,
                      ns.duration_s, ns.physics_rate_hz)
    ns.out.mkdir(parents=True, exist_ok=True)
    with open(ns.out / "trajectory.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        writer.writerows(rows)
    resolved = {"swimmer": dataclasses.asdict(params), "water": dataclasses.asdict(water),
                "inertia_kg_m2": params.inertia_kg_m2, "physics_rate_hz": ns.physics_rate_hz,
                "measured_onset_s": onset}
    (ns.out / "params.json").write_text(json.dumps(resolved, indent=2))
    plot(rows, onset, ns.step_at_s, ns.out / "step_response.png")
    print(json.dumps({"out": str(ns.out), "onset_s": onset, "rows": len(rows)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
