"""research.studies.benchmark (``experiments benchmark``): the ladder's levels are PLAN.md section 3's values
and resolve the same through the sim service's own parser; trials that go on after a loss beyond recovery
give the same lost runs and rewards on the batched engine as on the in-process PyBullet stack at L6 (every
level parameter at once, scenario resets included); the quick mode writes its report and its numbers agree
(events vs exposure vs rate, the CI around the estimate, the per-trial loss events from the lost runs)."""
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from research.studies import loss_events as le
from research.studies.benchmark import (
    BATCHED_UNSUPPORTED,
    LEVELS,
    batched_continuing_trials,
    inprocess_continuing_trials,
    level_sim_flags,
    level_world,
)
from services.dqn.config import shipped_policy
from services.pid.core import PidConfig
from sim.core import WorldParams
from tests.conftest import ROOT

PLAN = {  # results/benchmark/PLAN.md section 3: level -> (WorldParams group, field, L0 value, level value)
    "L1": [("diver", "forward_speed_m_s", (0.5, 0.775), (0.65, 0.775)),
           ("diver", "lateral_speed_max_m_s", 0.35, 0.35), ("diver", "vertical_speed_max_m_s", 0.35, 0.35),
           ("diver", "segment_s", (5.0, 5.0), (2.5, 5.0)), ("diver", "turn_rate_max_rad_s", 0.25, 0.35)],
    "L2": [("water", "current_max_m_s", (0.2, 0.2, 0.05), (0.5, 0.5, 0.05)), ("water", "current_variation_m_s", 0.05, 0.2),
           ("water", "current_period_s", 60.0, 7.0), ("water", "wave_amplitude_m", 0.25, 0.64),
           ("water", "wave_period_s", 6.0, 6.7)],
    "L3": [("swimmer", "buoyancy_coef", 1.0, 0.975)],
    "L4": [("camera", "turbidity", 0.0, 0.6), ("oracle", "miss_rate_scale", 1.0, 3.0)],
    "L5": [("swimmer", "transport_delay_s", 0.35, 0.5), ("oracle", "latency_frames", 0, 1)],
}
PLAN["L6"] = [row for level in ("L1", "L2", "L3", "L4", "L5") for row in PLAN[level]]
GROUPS = ("sim", "swimmer", "water", "camera", "diver", "oracle")


def test_levels_are_the_plans_values_and_nothing_else():
    plan_text = (ROOT / "results" / "benchmark" / "PLAN.md").read_text()
    base = WorldParams()
    assert level_world("L0") == base and LEVELS["L0"] == {}
    assert set(LEVELS) == {"L0", *PLAN}
    for level, rows in PLAN.items():
        world = level_world(level)
        named = set()
        for group, name, l0, value in rows:
            assert getattr(getattr(base, group), name) == l0, (level, name)  # the plan's L0 value is the default
            assert getattr(getattr(world, group), name) == value, (level, name)
            assert f"`{name}`" in plan_text
            named.add((group, name))
        for group in GROUPS:  # every other field stays at L0
            for f in dataclasses.fields(getattr(base, group)):
                if (group, f.name) not in named:
                    assert getattr(getattr(world, group), f.name) == getattr(getattr(base, group), f.name), (level, f.name)
        assert level not in BATCHED_UNSUPPORTED


@pytest.mark.parametrize("level", sorted(LEVELS))
def test_level_flags_resolve_the_same_through_the_sim_services_parser(level):
    from services.runtime.service import parse_config
    from services.sim.__main__ import WORLD_GROUPS, build_parser

    _ns, configs = parse_config(build_parser(), tuple(WORLD_GROUPS.values()), level_sim_flags(level))
    assert WorldParams(**dict(zip(WORLD_GROUPS, configs))) == level_world(level)


def assert_same_trials(batched, inprocess):
    assert len(batched) == len(inprocess)
    for b, r in zip(batched, inprocess):
        for key in ("seed", "frames", "lost_frames", "resets", "tracking_length", "loss_events", "lost_runs",
                    "visible_frames"):
            assert b[key] == r[key], key
        for key in ("immediate_reward_yaw", "immediate_reward_pitch", "cumulative_reward_yaw", "cumulative_reward_pitch"):
            assert b[key] == pytest.approx(r[key], abs=1e-6), key


def test_continuing_trials_at_L6_equal_the_in_process_stacks_with_scenario_resets():
    """A weak PID at L6 loses the diver beyond recovery and goes on after the reset: the batched engine and the
    in-process PyBullet stack give the same lost runs frame by frame, the same resets and rewards."""
    world = level_world("L6")
    weak = PidConfig(yaw_kp=0.02, yaw_ki=0.0, yaw_kd=0.0, pitch_kp=0.02, pitch_ki=0.0, pitch_kd=0.0)
    seeds, frames = [20901, 20902], 700  # lost beyond recovery at frames 396 and 265
    batched = batched_continuing_trials(None, 20, seeds, frames, "pid_only", world, pid=weak)
    inprocess = inprocess_continuing_trials(None, 20, seeds, frames, "pid_only", world, pid=weak)
    assert_same_trials(batched, inprocess)
    assert all(r["resets"] >= 1 and r["frames"] == frames for r in batched)  # went on after the loss
    policy = shipped_policy(20)
    if policy.is_file():
        assert_same_trials(batched_continuing_trials(policy, 20, seeds[:1], 300, "rl_only", world),
                           inprocess_continuing_trials(policy, 20, seeds[:1], 300, "rl_only", world))


def check_trial(trial: dict) -> None:
    """A trial's loss events, exposure and time to first loss from its lost runs (PLAN.md section 4)."""
    lost = np.zeros(trial["frames"], bool)
    for start, length in trial["lost_runs"]:
        assert not lost[start:start + length].any()
        lost[start:start + length] = True
    assert int(lost.sum()) == trial["lost_frames"]
    for t in le.THRESHOLDS:
        got, want = trial["loss_events"][str(t)], le.loss_events(lost, t)
        assert got == {"events": want.events, "exposure_frames": want.exposure_frames,
                       "time_to_first_loss": want.time_to_first_loss, "censored": want.censored}
        over = [(s, n) for s, n in trial["lost_runs"] if n > t]
        assert got["events"] == len(over)
        assert got["exposure_frames"] == trial["frames"] - sum(n - t - 1 for _, n in over)
        assert got["censored"] == (not over)
        assert got["time_to_first_loss"] == (over[0][0] + t + 1 if over else trial["frames"])
    assert trial["resets"] == trial["loss_events"]["250"]["events"]


def test_quick_mode_writes_a_consistent_report(tmp_path):
    out = tmp_path / "bench"
    run = subprocess.run([sys.executable, "-m", "research.studies.experiments", "benchmark", "--quick", "--out", str(out)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    report = (out / "report.md").read_text()
    for text in ("Not the plan's confirmatory run", "*shipped* policies", "configured gains", "cover the trials only",
                 "### L0: nominal", "### L6: all of them", "![rates](rates.png)", "![reward](reward.png)"):
        assert text in report
    assert (out / "rates.png").stat().st_size > 1000 and (out / "reward.png").stat().st_size > 1000
    data = json.loads((out / "benchmark.json").read_text())
    assert list(data["figures"]) == ["L0", "L6"] and data["trials"] == 3 and data["frames"] == 800
    events_seen = 0
    for level, fig in data["figures"].items():
        assert data["engines"][level]["engine"] == "batched"
        assert fig["arms"].keys() == {"PID", "DQN H=5", "DQN H=10", "DQN H=20", "DQN H=30"}
        for arm, a in fig["arms"].items():
            trials = json.loads((out / level / arm.replace(" ", "_").replace("=", "") / "trials.json").read_text())["trials"]
            assert [t["seed"] for t in trials] == data["seeds"] and all(t["frames"] == 800 for t in trials)
            for trial in trials:
                check_trial(trial)
            for t in le.THRESHOLDS:
                r = a["rates"][str(t)]
                assert r["events"] == sum(tr["loss_events"][str(t)]["events"] for tr in trials)
                hours = sum(tr["loss_events"][str(t)]["exposure_frames"] for tr in trials) / le.FRAMES_PER_HOUR
                assert r["exposure_hours"] == pytest.approx(hours) and hours <= 3 * 800 / le.FRAMES_PER_HOUR
                assert r["rate"] == pytest.approx(r["events"] / hours)
                assert r["ci95"][0] <= r["rate"] <= r["ci95"][1]
                if r["events"] == 0:
                    assert r["upper95"] == pytest.approx(-np.log(0.05) / hours)
                events_seen += r["events"]
            for axis in ("yaw", "pitch"):
                rw = a["reward"][axis]
                assert rw["mean"] == pytest.approx(np.mean([tr[f"immediate_reward_{axis}"] for tr in trials]))
                assert rw["ci95"][0] <= rw["mean"] <= rw["ci95"][1]
        for arm, c in fig["comparisons"].items():
            for t in le.THRESHOLDS:
                r, dqn, pid = c["ratio"][str(t)], fig["arms"][arm]["rates"][str(t)], fig["arms"]["PID"]["rates"][str(t)]
                assert (r["dqn_events"], r["pid_events"]) == (dqn["events"], pid["events"])
                if pid["events"] and isinstance(r["ratio"], float):
                    assert r["ratio"] == pytest.approx(dqn["rate"] / pid["rate"])
            for axis in ("yaw", "pitch"):
                d = c["reward_difference"][axis]
                assert d["difference"] == pytest.approx(fig["arms"][arm]["reward"][axis]["mean"]
                                                        - fig["arms"]["PID"]["reward"][axis]["mean"])
                assert d["ci95"][0] <= d["difference"] <= d["ci95"][1]
    assert events_seen > 0  # the quick mode does see losses (L6, the weakest policy)
    again = subprocess.run([sys.executable, "-m", "research.studies.experiments", "benchmark", "--quick", "--levels", "L6",
                            "--arms", "H5", "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "made now: 0, reused from an earlier run: 2" in (out / "report.md").read_text()
