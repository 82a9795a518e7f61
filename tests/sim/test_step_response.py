"""sim.step_response writes its CSV/JSON/PNG; on the coupled model it starts after the delay and couples axes."""
import csv
import gzip
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from sim.params import WaterParams
from tests.conftest import ROOT


def params_inertia_z() -> float:
    from sim.params import SwimmerParams

    return SwimmerParams().inertia_kg_m2[2]


def test_step_response_tool_writes_trajectory_params_and_plot(tmp_path):
    out = subprocess.run([sys.executable, "-m", "sim.step_response", "--yaw-rate-rad-s", "0.3", "--duration-s", "3",
                          "--transport-delay-s", "0.4", "--hydro", "simple", "--out", str(tmp_path)], cwd=ROOT,
                         capture_output=True, text=True, check=True)
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    # simple model: after the dead time the rate follows two first-order lags in series, the gait's
    # (0.15 s) and the body's I_z / D_z; it passes 10% of the step where
    # 1 - (t1 exp(-t / t1) - t2 exp(-t / t2)) / (t1 - t2) = 0.1 (bisection)
    t1, t2 = 0.15, params_inertia_z() / 3.0
    lo, hi = 0.0, 2.0
    for _ in range(60):
        mid = (lo + hi) / 2
        y = 1 - (t1 * math.exp(-mid / t1) - t2 * math.exp(-mid / t2)) / (t1 - t2)
        lo, hi = (mid, hi) if y < 0.1 else (lo, mid)
    assert abs(summary["onset_s"] - (0.4 + lo)) <= 0.02  # two 10 ms physics steps of discretisation
    rows = list(csv.DictReader(gzip.open(tmp_path / "trajectory.csv.gz", "rt", newline="")))
    assert len(rows) == 300 and float(rows[-1]["t_s"]) == 3.0
    assert float(rows[-1]["wz_rad_s"]) < -0.2  # turning right
    params = json.loads((tmp_path / "params.json").read_text())
    assert params["swimmer"]["transport_delay_s"] == 0.4 and params["swimmer"]["rho_kg_m3"] == 1000.0
    assert (tmp_path / "step_response.png").stat().st_size > 10_000


def test_step_response_on_the_coupled_model_starts_after_the_delay_and_couples_axes(tmp_path):
    out = subprocess.run([sys.executable, "-m", "sim.step_response", "--speed-m-s", "0.6", "--yaw-rate-rad-s", "0.4",
                          "--step-at-s", "3", "--duration-s", "8", "--out", str(tmp_path)], cwd=ROOT,
                         capture_output=True, text=True, check=True)
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["onset_s"] >= 0.35  # never before the transport delay
    rows = list(csv.DictReader(gzip.open(tmp_path / "trajectory.csv.gz", "rt", newline="")))
    # a turn at speed makes the hull slip sideways, outward (to the left in a right turn): the axes are coupled
    last = rows[-1]
    yaw = float(last["yaw_rad"])
    sway = -math.sin(yaw) * float(last["vx_m_s"]) + math.cos(yaw) * float(last["vy_m_s"])
    assert sway > 0.1
    # the side force's lever banks the hull into the turn (tests/sim/test_swimmer_coupled.py, the P loop); the PI
    # autopilot's roll hold takes the steady bank out
    assert abs(float(last["roll_rad"])) < math.radians(0.2)
    params = json.loads((tmp_path / "params.json").read_text())
    assert params["swimmer"]["hydro"] == "coupled"


def _drift_x(water, seconds=30.0):
    from sim.params import SwimmerParams
    from sim.step_response import run

    rows, _ = run(SwimmerParams(), water, speed=0.0, pitch=0.0, yaw=0.0, step_at_s=0.0, duration_s=seconds)
    return rows[-1]


def test_step_response_honours_water_and_a_given_current_acts_exactly_as_given():
    from sim.params import SwimmerParams, WaterParams
    from sim.swimmer import SwimmerSim

    # released at rest in a 0.3 m/s current, the robot is taken up by surge drag alone: slip
    # v0 / (1 + k v0 t / M), so it has moved v0 t - (M / k) ln(1 + k v0 t / M) (M = m + X_u', k = 1/2 rho C_d A)
    p = SwimmerParams()
    mass = p.mass_kg + SwimmerSim(p).added_mass.surge_kg
    k = 0.5 * p.rho_kg_m3 * p.cd_x * p.area_x_m2
    v0, t = 0.3, 30.0
    expected_x = v0 * t - mass / k * math.log(1 + k * v0 * t / mass)
    expected_vx = v0 - v0 / (1 + k * v0 * t / mass)
    # auto (the default): a given current acts alone, steady; no random draw is added to it, whatever
    # the draw's bounds
    for water in (WaterParams(current_m_s=(0.3, 0.0, 0.0), current_max_m_s=(0.2, 0.2, 0.05)),
                  WaterParams(water="on", current_m_s=(0.3, 0.0, 0.0), current_variation_m_s=0.0,
                              wave_amplitude_m=0.0)):
        row = _drift_x(water, t)
        assert row[1] == abs(row[1]) and abs(row[1] - expected_x) < 0.01 * expected_x
        assert abs(row[7] - expected_vx) < 0.003 and abs(row[2]) < 1e-3 and abs(row[8]) < 1e-3
    # on: the waves act too (the robot at 5 m moves along z); off: still water whatever the current
    assert abs(_drift_x(WaterParams(water="on", current_m_s=(0.3, 0.0, 0.0)), 6.0)[9]) > 0.01
    still = _drift_x(WaterParams(water="off", current_m_s=(0.3, 0.0, 0.0)), 5.0)
    assert max(abs(v) for v in still[1:3]) < 1e-9


@pytest.mark.parametrize("axis", ["yaw", "pitch"])
@pytest.mark.parametrize("speed", [0.3, 0.6, 1.0])
def test_rate_steps_reach_the_command_with_the_pi_autopilot_and_the_p_loops_closed_form_without(axis, speed):
    # the P loop with the nominal damping feed-forward (p_nominal): I w' = (D + K) (s - w) - N u w at rest in the
    # rate, K = I / tau - D, N the lift's rate damping per unit speed (M_q 19.26, N_r 1.40 kg m: sim/README.md)
    # gives w / s = (I / tau) / (I / tau + N u) with the rate's own damping alone, an upper bound (the coupled
    # sway and heave damp it further: 0.03-0.16 below it); the scheduled PI (pi_scheduled) reaches s itself.
    # A small step held 8 s, the mean over its last 3 s
    from sim.dynamics import _model_row
    from sim.hydro import lift_rate_damping, slender_lift
    from sim.params import SwimmerParams
    from sim.step_response import run, step_metrics

    step = {"yaw": 0.2, "pitch": 0.05}[axis]
    achieved = {}
    for autopilot in ("p_nominal", "pi_scheduled"):
        p = SwimmerParams(autopilot=autopilot, gyro_noise_rad_s=0.0, roll_noise_rad=0.0)
        rows, _ = run(p, WaterParams(), speed, step if axis == "pitch" else 0.0, step if axis == "yaw" else 0.0, 4.0, 12.0)
        a = np.array(rows)
        rate = -a[:, 12] if axis == "yaw" else a[:, 11]
        achieved[autopilot] = rate[a[:, 0] > 9.0].mean() / step
        assert step_metrics(rows, axis, step, 4.0)["gain"] == pytest.approx(
            rate[(a[:, 0] > 5.5) & (a[:, 0] <= 7.0)].mean() / step, rel=0.02)
    k = {"yaw": 2, "pitch": 1}[axis]
    p = SwimmerParams()
    i_total = _model_row(p, 0.01)["mass_diag"][3 + k]
    lift = slender_lift(p.length_m, p.width_m, p.height_m, p.flipper_area_m2 / p.flipper_span_m, p.flipper_span_m,
                        p.rho_kg_m3)
    n = lift_rate_damping(lift, p.length_m, [(x, y) for x in p.flipper_x_m for y in (p.flipper_y_m, -p.flipper_y_m)])[k]
    assert n == pytest.approx({"yaw": 1.40, "pitch": 19.26}[axis], abs=0.01)
    closed = (i_total / p.autopilot_tau_s) / (i_total / p.autopilot_tau_s + n * speed)
    assert achieved["p_nominal"] < closed  # the turn's side slip and the pitching hull's heave add damping beyond N
    assert achieved["p_nominal"] > closed - 0.2
    assert achieved["pi_scheduled"] == pytest.approx(1.0, abs=0.03)


def test_the_step_table_prints_every_axis_and_speed():
    out = subprocess.run([sys.executable, "-m", "sim.step_response", "--table"], cwd=ROOT, capture_output=True,
                         text=True, check=True, timeout=120).stdout
    rows = [line for line in out.splitlines() if line.startswith(("| yaw", "| pitch"))]
    assert [(r.split("|")[1].strip(), float(r.split("|")[3])) for r in rows] == [
        (axis, speed) for axis in ("yaw", "pitch") for speed in (0.3, 0.6, 1.0)]
    assert all(0.95 <= float(r.split("|")[4]) <= 1.05 for r in rows)  # the PI autopilot reaches the command
