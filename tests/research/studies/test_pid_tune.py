"""Equal tuning of the PID (PLAN.md section 7): candidates side by side in one batch run as each alone, the
successive-halving budget arithmetic by hand, the candidate distributions, and the quick search end to end."""
from __future__ import annotations

import json

import numpy as np
import pytest

from research.engine.levels import level_world
from research.engine.trials import batched_continuing_trials
from research.gains import pre_search_pid
from research.studies import pid_tune
from services.pid.core import PidConfig
from services.runtime.provenance import read_json


def test_candidates_in_one_batch_run_as_each_alone():
    """Three gain sets x two seeds in one batch, against each gain set's trials run on its own (the path the
    benchmark's PID arm runs, checked against the in-process stack in test_benchmark.py)."""
    pids = [PidConfig(), PidConfig(yaw_kp=1.5, yaw_kd=0.2, pitch_kp=1.0, pitch_kd=0.2),
            PidConfig(yaw_kp=0.1, yaw_ki=0.0, pitch_kp=0.2, pitch_ki=0.4, pitch_kd=0.5)]
    seeds, world = [1000, 1001], level_world("L6")
    together = batched_continuing_trials(None, 20, seeds * 3, 600, mode="pid_only", world=world,
                                         pid=[p for p in pids for _ in seeds])
    # seeds * 3 interleaves the seeds: trial 2k is seed 1000, 2k + 1 seed 1001, of gain set k
    for k, pid in enumerate(pids):
        alone = batched_continuing_trials(None, 20, seeds, 600, mode="pid_only", world=world, pid=pid)
        for mine, theirs in zip(together[2 * k:2 * k + 2], alone):
            assert mine["lost_frames"] == theirs["lost_frames"] and mine["loss_events"] == theirs["loss_events"]
            for axis in ("yaw", "pitch"):
                assert mine[f"immediate_reward_{axis}"] == pytest.approx(theirs[f"immediate_reward_{axis}"], rel=1e-12)
    rewards = {round(r["immediate_reward_yaw"], 6) for r in together}
    assert len(rewards) > 2  # the gain sets do act differently


def test_per_env_configs_may_differ_only_in_the_rate_gains():
    with pytest.raises(ValueError, match="speed_kp"):
        batched_continuing_trials(None, 20, [1000, 1001], 10, mode="pid_only", pid=[PidConfig(), PidConfig(speed_kp=1.0)])


def test_the_halving_budget_by_hand():
    # rung 0: n x 2 trials, rung 1: ceil(n/3) x 4 new, rung 2: ceil(ceil(n/3)/3) x 12 new; 1,500 frames a trial
    assert pid_tune.screen_frames(9) == (9 * 2 + 3 * 4 + 1 * 12) * 1500 == 63_000
    assert pid_tune.screen_frames(100) == (100 * 2 + 34 * 4 + 12 * 12) * 1500 == 720_000
    assert pid_tune.screen_frames(99) == (99 * 2 + 33 * 4 + 11 * 12) * 1500 == 693_000
    assert pid_tune.candidates_for_budget(900_000 + 700_500, 900_000) == 99


def test_random_candidates_follow_the_plans_distributions():
    base = pre_search_pid()
    cands = pid_tune.random_candidates(3000, seed=4)
    for name in pid_tune.GAINS:
        v = np.array([c[name] for c in cands])
        b = getattr(base, name)
        if name.endswith("_ki"):
            zeros = int(np.sum(v == 0.0))
            assert abs(zeros - 1000) < 4 * np.sqrt(3000 * (1 / 3) * (2 / 3))
            assert v.max() <= 10 * b and np.mean(v[v > 0]) == pytest.approx(5 * b, rel=0.1)
        else:
            assert v.min() >= 0.1 * b and v.max() <= 10 * b
            assert np.median(v) == pytest.approx(b, rel=0.15)  # log-uniform: the median is the base gain


def test_the_quick_search_writes_a_finalist_as_best(tmp_path):
    assert pid_tune.main(["--quick", "--out", str(tmp_path)]) == 0
    result = read_json(tmp_path / "search.json.gz")
    finals = [result["candidates"][i] for i in result["ranking"]]
    assert [tuple(c["validation"]["objective"]) for c in finals] == sorted(tuple(c["validation"]["objective"]) for c in finals)
    assert json.loads((tmp_path / "best.json").read_text()) == finals[0]["gains"]
    assert len(result["candidates"]) == 9 and result["candidates"][0]["name"] == "configured"
    rungs = [len(c["rungs"]) for c in result["candidates"]]
    assert sorted(rungs) == [1] * 6 + [2] * 2 + [3]  # 9 -> 3 -> 1
    assert "B_PID = B_DQN" in (tmp_path / "report.md").read_text()


def test_a_search_without_a_budget_is_refused_in_one_line(capsys):
    assert pid_tune.main(["--out", "/nonexistent"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_screening_and_validation_run_on_the_changed_robot():
    """--model-change: every screening trial (both levels) and validation trial runs the changed swimmer, the
    same as trials asked for on that robot directly."""
    from research.engine import plateau
    from research.engine.model_changes import changed_world

    gains = {g: getattr(PidConfig(), g) for g in pid_tune.GAINS}
    nominal = pid_tune.screening_trials([gains], 0, 2, 300)[0]
    failed = pid_tune.screening_trials([gains], 0, 2, 300, "right_rear_flipper_failed")[0]
    direct = batched_continuing_trials(None, 20, [pid_tune.SCREEN_SEED0 + 1], 300, mode="pid_only",
                                       world=changed_world(level_world("L6"), "right_rear_flipper_failed"),
                                       pid=[PidConfig()])
    assert failed[1]["immediate_reward_yaw"] == pytest.approx(direct[0]["immediate_reward_yaw"], rel=1e-12)
    assert [r["immediate_reward_yaw"] for r in failed] != [r["immediate_reward_yaw"] for r in nominal]
    a, b = (plateau.validate_pids([PidConfig()], 300, change)[0] for change in (None, "damping_x3_negative_buoyancy"))
    assert a["validation_frames"] == b["validation_frames"] and a["objective"] != b["objective"]
