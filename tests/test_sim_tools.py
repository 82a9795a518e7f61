"""sim.step_response writes its CSV/JSON/PNG; the gymnasium env passes gymnasium's checker."""
import csv
import json
import math
import subprocess
import sys

import gymnasium
import numpy as np
from gymnasium.utils.env_checker import check_env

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
    rows = list(csv.DictReader(open(tmp_path / "trajectory.csv")))
    assert len(rows) == 300 and float(rows[-1]["t_s"]) == 3.0
    assert float(rows[-1]["wz_rad_s"]) < -0.2  # turning right
    params = json.loads((tmp_path / "params.json").read_text())
    assert params["swimmer"]["transport_delay_s"] == 0.4 and params["swimmer"]["rho_kg_m3"] == 1000.0
    assert (tmp_path / "step_response.png").stat().st_size > 10_000


def test_gym_env_is_the_stack_as_the_dqn_sees_it_passes_the_checker_and_is_seeded():
    import research.harness.gym_env  # noqa: F401  registers AquaTrack-v0
    from services.dqn.reward import RewardConfig

    env = gymnasium.make("AquaTrack-v0", history=5)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.observation_space.shape == (30,) and env.action_space.n == 81
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=4)
        env.action_space.seed(4)
        rewards, ended = [], None
        for _ in range(400):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            assert set(info) == {"reward_yaw", "reward_pitch"} and r == info["reward_yaw"] + info["reward_pitch"]
            rewards.append(r)
            if term or trunc:
                ended = (term, trunc)
                break
        runs.append((rewards, ended))
    assert runs[0] == runs[1] and runs[0][0]
    if runs[0][1] == (True, False):  # lost: the chain ends with the lost penalty, as the controller stores it
        assert runs[0][0][-1] == RewardConfig().lost_penalty
        obs, _ = env.reset()  # no seed: the spiral search re-acquires in the same world
        assert env.observation_space.contains(obs)
    multi = gymnasium.make("AquaTrack-v0", history=5, action_type="multidiscrete")
    obs, _ = multi.reset(seed=0)
    obs, *_ = multi.step(np.array([4, 4]))
    assert multi.observation_space.contains(obs) and list(multi.action_space.nvec) == [9, 9]


def test_step_response_on_the_coupled_model_starts_after_the_delay_and_couples_axes(tmp_path):
    out = subprocess.run([sys.executable, "-m", "sim.step_response", "--speed-m-s", "0.6", "--yaw-rate-rad-s", "0.4",
                          "--step-at-s", "3", "--duration-s", "8", "--out", str(tmp_path)], cwd=ROOT,
                         capture_output=True, text=True, check=True)
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["onset_s"] >= 0.35  # never before the transport delay
    rows = list(csv.DictReader(open(tmp_path / "trajectory.csv")))
    assert abs(float(rows[-1]["roll_rad"])) > 0.01  # a turn at speed moves roll: the axes are coupled
    params = json.loads((tmp_path / "params.json").read_text())
    assert params["swimmer"]["hydro"] == "coupled"


def test_sb3_baseline_quick_trains_both_and_reports_them_beside_the_project_policy(tmp_path):
    import pytest

    pytest.importorskip("stable_baselines3")
    out = subprocess.run([sys.executable, "-m", "research.studies.sb3_baseline", "--out", str(tmp_path), "--quick"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads((tmp_path / "sb3.json").read_text())
    assert set(report["columns"]) == {"project DQN H=20 (shipped)", "SB3 DQN", "SB3 PPO"}
    assert all(c["tracking_length"]["n"] == 2 for c in report["columns"].values())
    assert report["training"]["dqn"]["timesteps"] == 600 and (tmp_path / "ppo.zip").is_file()
