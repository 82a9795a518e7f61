"""Step response of the simulated robot: swims at a constant speed, steps the yaw and/or pitch rate
command, and writes the state trajectory (gzip-compressed CSV), the resolved physical parameters (JSON) and a plot
(PNG) of the rates against their commands, roll, pitch and yaw angles, and depth.

Headless, no bus; ``--hydro coupled|simple`` picks the hydrodynamic model. The paper's delay figure
is the onset marked on the plot. Water (``--water``): ``off`` still water; ``auto`` (default) still
water unless ``--current-m-s`` is given, then that current alone, steady (no waves, no slow
variation); ``on`` the water as its flags give it (mean current, slow variation, waves). The mean
current is always exactly ``--current-m-s``: this tool draws no random current (the random
scenario's draw within ``--current-max-m-s`` is not made here). Example, a 0.4 rad/s yaw step at 0.6 m/s on the coupled model:

    python -m sim.step_response --speed-m-s 0.6 --yaw-rate-rad-s 0.4 --step-at-s 4 --duration-s 12 \
        --hydro coupled --out runs/step
"""
from __future__ import annotations

import csv
import dataclasses
import gzip
import io
import json
from pathlib import Path

import numpy as np

from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import HelpFormatter, add_config_args, at_least, config_from_args, replace
from sim.params import PHYSICS_RATE_HZ, SwimmerParams, WaterParams
from sim.swimmer import SwimmerSim

COLUMNS = ("t_s", "x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad", "vx_m_s", "vy_m_s", "vz_m_s",
           "wx_rad_s", "wy_rad_s", "wz_rad_s", "depth_m", "cmd_speed_m_s", "cmd_pitch_rate_rad_s",
           "cmd_yaw_rate_rad_s")


def resolve_water(water: WaterParams) -> tuple[WaterParams, bool]:
    """The water this tool runs in and whether it is on (module docstring: ``--water``)."""
    if water.water == "on":
        return water, True
    if water.water == "auto" and any(c != 0.0 for c in water.current_m_s):
        return replace(water, current_variation_m_s=0.0, wave_amplitude_m=0.0), True
    return water, False


def run(params: SwimmerParams, water: WaterParams, speed: float, pitch: float, yaw: float, step_at_s: float,
        duration_s: float, physics_rate_hz: float = PHYSICS_RATE_HZ) -> tuple[list[tuple], float]:
    """The speed is commanded from t = 0, the rate step at step_at_s (both at t = 0 when it is 0).
    The onset is the first time after the step that a body rate moves more than 10% of the step
    beyond its value at the step (NaN without a rate step). The water: resolve_water."""
    water, water_on = resolve_water(water)
    sim = SwimmerSim(params, water, physics_rate_hz=physics_rate_hz, control_rate_hz=physics_rate_hz)
    sim.reset(water_on=water_on, draw_current=False)
    sim.set_command(speed_m_s=speed)
    rows = []
    commanded = False
    onset = float("nan")
    step = max(abs(pitch), abs(yaw))
    rates_at_step = np.zeros(2)
    while sim.t_s < duration_s - 1e-9:
        if not commanded and sim.t_s >= step_at_s - 1e-9:
            sim.set_command(speed_m_s=speed, pitch_rate_rad_s=pitch, yaw_rate_rad_s=yaw)
            commanded = True
            rates_at_step = sim.state().angular_velocity_body_rad_s[1:].copy()
        sim.step_physics()
        s = sim.state()
        w = s.angular_velocity_body_rad_s
        if commanded and step > 0 and np.isnan(onset) and np.abs(w[1:] - rates_at_step).max() > 0.1 * step:
            onset = sim.t_s - sim.dt_s - step_at_s
        cmd = sim.command
        rows.append((s.t_s, *s.position_m, *s.rpy_rad, *s.linear_velocity_m_s, *w, s.depth_m, cmd[0], cmd[2], cmd[3]))
    sim.close()
    return rows, onset


TABLE_SPEEDS_M_S = (0.3, 0.6, 1.0)
TABLE_STEPS_RAD_S = {"yaw": 0.4, "pitch": 0.2}
"""--table: the speeds and rate steps of sim/README.md's step-response table (issue 40)."""
TABLE_STEP_AT_S = 4.0
TABLE_AFTER_S = {"yaw": 15.0, "pitch": 3.0}
"""How long each step runs [s]: a pitch step holds 3 s (0.6 rad nose down), before the robot turns over."""
TABLE_GAIN_WINDOW_S = (1.5, 3.0)
"""The achieved / commanded rate is the mean over this window after the step [s]."""


def step_metrics(rows: list[tuple], axis: str, command: float, step_at_s: float) -> dict:
    """One table row's figures from a run with the step on ``axis``: achieved / commanded rate (mean over
    TABLE_GAIN_WINDOW_S after the step), the time from the command to 90% of it (transport delay included;
    NaN if never), and the other axes' coupling: the largest change of roll and pitch angle [rad] and of the
    other body rate [rad/s] after the step."""
    a = np.array(rows)
    after = a[:, 0] > step_at_s + 1e-9
    rate = {"yaw": -a[:, 12], "pitch": a[:, 11]}  # positive right, positive nose down (plot's convention)
    other = rate["pitch" if axis == "yaw" else "yaw"]
    t = a[after, 0] - step_at_s
    achieved = rate[axis][after] / command
    window = (t >= TABLE_GAIN_WINDOW_S[0]) & (t <= TABLE_GAIN_WINDOW_S[1])
    reached = np.flatnonzero(achieved >= 0.9)
    at = np.flatnonzero(~after)[-1]
    return {"gain": float(achieved[window].mean()), "t90_s": float(t[reached[0]]) if len(reached) else float("nan"),
            "roll_rad": float(np.abs(a[after, 4] - a[at, 4]).max()),
            "pitch_rad": float(np.abs(a[after, 5] - a[at, 5]).max()) if axis == "yaw" else float("nan"),
            "other_rate_rad_s": float(np.abs(other[after] - other[at]).max())}


def step_table(params: SwimmerParams, water: WaterParams) -> str:
    """sim/README.md's step-response table (markdown): each of TABLE_STEPS_RAD_S at each TABLE_SPEEDS_M_S."""
    lines = [f"autopilot {params.autopilot}, {params.hydro} model: the rate step {TABLE_STEP_AT_S:g} s after the "
             f"speed command, then {TABLE_AFTER_S['yaw']:g} s (yaw) or {TABLE_AFTER_S['pitch']:g} s (pitch); "
             f"achieved / commanded: the mean over {TABLE_GAIN_WINDOW_S[0]:g}-{TABLE_GAIN_WINDOW_S[1]:g} s "
             "after the step; coupling: the largest change after it", "",
             "| axis | step [rad/s] | speed [m/s] | achieved / commanded | to 90% [s] | roll [rad] | pitch [rad] | "
             "other rate [rad/s] |", "|---|---|---|---|---|---|---|---|"]
    for axis, step in TABLE_STEPS_RAD_S.items():
        for speed in TABLE_SPEEDS_M_S:
            rows, _ = run(params, water, speed, step if axis == "pitch" else 0.0, step if axis == "yaw" else 0.0,
                          TABLE_STEP_AT_S, TABLE_STEP_AT_S + TABLE_AFTER_S[axis])
            f = step_metrics(rows, axis, step, TABLE_STEP_AT_S)
            t90 = f"{f['t90_s']:.2f}" if np.isfinite(f["t90_s"]) else "never"
            pitch = f"{f['pitch_rad']:.4f}" if np.isfinite(f["pitch_rad"]) else "(the step)"
            lines.append(f"| {axis} | {step:g} | {speed:g} | {f['gain']:.3f} | {t90} | {f['roll_rad']:.4f} | "
                         f"{pitch} | {f['other_rate_rad_s']:.4f} |")
    return "\n".join(lines)


def plot(rows: list[tuple], onset_s: float, step_at_s: float, path: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = np.array(rows)
    fig, axes = plt.subplots(5, 1, figsize=(7.5, 11), sharex=True)
    panels = [
        (axes[0], [(a[:, 16], "k--", "yaw rate command"), (-a[:, 12], "C0", "yaw rate (positive right)")], "rad/s"),
        (axes[1], [(a[:, 15], "k--", "pitch rate command"), (a[:, 11], "C1", "pitch rate (positive nose down)")], "rad/s"),
        (axes[2], [(np.degrees(a[:, 4]), "C2", "roll (positive right side down)"),
                   (np.degrees(a[:, 5]), "C3", "pitch angle (positive nose down)")], "deg"),
        (axes[3], [(np.degrees(np.unwrap(a[:, 6])), "C4", "yaw angle (positive left)")], "deg"),
        (axes[4], [(a[:, 13], "C5", "depth")], "m"),
    ]
    for ax, curves, unit in panels:
        for values, style, label in curves:
            ax.plot(a[:, 0], values, style, label=label)
        ax.set_ylabel(unit)
        # a minimum range, so that float noise (1e-18) is not drawn as a response
        lo, hi = ax.get_ylim()
        min_span = {"rad/s": 0.2, "deg": 2.0, "m": 0.2}[unit]
        if hi - lo < min_span:
            mid = (hi + lo) / 2
            ax.set_ylim(mid - min_span / 2, mid + min_span / 2)
        ax.axvline(step_at_s, color="grey", lw=0.8)
        if np.isfinite(onset_s):
            ax.axvline(step_at_s + onset_s, color="red", lw=0.8, ls=":")
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
    axes[4].invert_yaxis()
    axes[4].set_xlabel("time [s]")
    onset = f"onset {onset_s * 1000:.0f} ms after the step" if np.isfinite(onset_s) else "no rate step"
    axes[0].set_title(f"{title}\n{onset}" if title else onset, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m sim.step_response", description=__doc__, formatter_class=HelpFormatter)
    parser.add_argument("--speed-m-s", type=float, default=0.0, help="forward speed command [m/s]")
    parser.add_argument("--pitch-rate-rad-s", type=float, default=0.0, help="pitch rate command [rad/s]")
    parser.add_argument("--yaw-rate-rad-s", type=float, default=0.3, help="yaw rate command [rad/s]")
    parser.add_argument("--step-at-s", type=at_least(float, 0.0), default=1.0,
                        help="time of the step; 0 for a constant command [s]")
    parser.add_argument("--duration-s", type=at_least(float, 0.04), default=6.0, help="simulated time [s]")
    parser.add_argument("--physics-rate-hz", type=at_least(float, 1.0), default=PHYSICS_RATE_HZ, help="physics rate [Hz]")
    parser.add_argument("--out", type=Path, default=Path("runs/step_response"), help="output folder")
    parser.add_argument("--table", action="store_true",
                        help="print sim/README.md's step-response table (yaw and pitch steps at 0.3, 0.6, 1.0 m/s) "
                             "instead of one run; writes nothing")
    add_config_args(parser, SwimmerParams)
    add_config_args(parser, WaterParams)
    ns = parser.parse_args(argv)
    params, water = config_from_args(SwimmerParams, ns), config_from_args(WaterParams, ns)
    if ns.table:
        print(step_table(params, water))
        return 0
    rows, onset = run(params, water, ns.speed_m_s, ns.pitch_rate_rad_s, ns.yaw_rate_rad_s, ns.step_at_s,
                      ns.duration_s, ns.physics_rate_hz)
    ns.out.mkdir(parents=True, exist_ok=True)
    # gzip-compressed with no timestamp in its header: the same run gives the same bytes (results/ stays small)
    with open(ns.out / "trajectory.csv.gz", "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0, filename="") as z, \
            io.TextIOWrapper(z, newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        writer.writerows(rows)
    water_used, water_on = resolve_water(water)
    resolved = {"swimmer": dataclasses.asdict(params), "water": dataclasses.asdict(water_used), "water_on": water_on,
                "inertia_kg_m2": params.inertia_kg_m2, "physics_rate_hz": ns.physics_rate_hz,
                "measured_onset_s": onset}
    (ns.out / "params.json").write_text(json.dumps(resolved, indent=2))
    title = (f"{params.hydro} model: speed {ns.speed_m_s} m/s, yaw rate step {ns.yaw_rate_rad_s} rad/s, "
             f"pitch rate step {ns.pitch_rate_rad_s} rad/s at {ns.step_at_s} s")
    plot(rows, onset, ns.step_at_s, ns.out / "step_response.png", title)
    print(json.dumps({"out": str(ns.out), "onset_s": onset, "rows": len(rows)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "step_response"))
