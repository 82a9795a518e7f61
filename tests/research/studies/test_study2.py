"""Study 2 as an experiment (research/studies/study2.py): the adaptation curve and its t interval by hand, and
the quick mode end to end: independent chains that learn, the frozen control at t = 0, the same held-out seeds
for every snapshot and reference, the changed robot everywhere."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from research.engine.model_changes import MODEL_CHANGES, changed_world
from research.statistics import t_interval
from research.studies import study2
from services.runtime.modelfile import sha256_of
from sim.core import WorldParams


def test_t_interval_by_hand():
    """(1, 2, 3, 4): mean 2.5, s = sqrt(5/3), t(0.975; 3) = 3.182446305284263."""
    mean, low, high = t_interval([1.0, 2.0, 3.0, 4.0])
    half = 3.182446305284263 * np.sqrt(5 / 3) / 2
    assert mean == 2.5 and (low, high) == pytest.approx((2.5 - half, 2.5 + half), rel=1e-12)
    assert t_interval([0.3, 0.3]) == (0.3, 0.3, 0.3)  # no spread, no interval


def test_adaptation_curve_and_how_fast():
    chains = [[0.5, 0.6, 0.7], [0.5, 0.62, 0.71], [0.5, 0.45, 0.69]]
    curve = study2.adaptation(chains, frozen=0.5)
    assert [c["t"] for c in curve] == [0, 1, 2] and curve[0]["difference"] == 0.0
    assert curve[2]["difference"] == pytest.approx(0.2)
    assert curve[1]["ci95"][0] < 0 < curve[2]["ci95"][0]  # t = 1 straddles 0, t = 2 lies above it
    assert study2.how_fast(curve) == 2
    assert study2.how_fast(study2.adaptation([[0.5, 0.4], [0.5, 0.45]], 0.5)) is None
    above, below = {"ci95": [0.1, 0.2]}, {"ci95": [-0.1, 0.2]}
    start = {"ci95": [0.0, 0.0]}
    assert study2.how_fast([start, above, below, above]) == 3  # above, below, above: from the last one on
    assert study2.how_fast([start, above, above, below]) is None


def weights_of(path):
    import torch

    state = torch.load(path, weights_only=False)  # the agent's checkpoint (services/dqn/agent.py save)
    return {f"{k}.{n}": t.numpy().copy() for k in ("q_current", "q_target") for n, t in state[k].items()}


def test_model_changes_reach_the_swimmer():
    damped = changed_world(WorldParams(), "damping_x3_negative_buoyancy").swimmer
    assert damped.angular_damping_scale == 3.0 and damped.buoyancy_coef == 0.97
    failed = changed_world(WorldParams(), "right_rear_flipper_failed").swimmer
    assert failed.flipper_faulty == (False, False, False, False, False, True)
    assert changed_world(WorldParams(), None) == WorldParams()
    with pytest.raises(ValueError, match="valid: " + ", ".join(MODEL_CHANGES)):
        changed_world(WorldParams(), "left_wing_missing")


def test_quick_mode_end_to_end(tmp_path):
    assert study2.main(["--quick", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "study2.json").read_text())
    cfg = study2.QUICK
    assert set(data["results"]) == set(MODEL_CHANGES)
    for change, r in data["results"].items():
        assert len(r["chains"]) == cfg.chains and all(len(c) == cfg.trials for c in r["chains"])
        # the chains share scenario seeds and differ in their learning seed
        assert [[t["seed"] for t in c] for c in r["chains"]] == [[study2.CHAIN_SEED0 + t for t in range(cfg.trials)]] * 2
        assert [c[0]["chain"] for c in r["chains"]] == list(range(cfg.chains))
        assert all(t["frames"] == cfg.trial_frames and 0 < t["updates"] <= cfg.trial_frames for c in r["chains"] for t in c)
        assert r["chains"][1][0]["start_sha256"] == sha256_of(study2.selected_policy(study2.POLICY_SET)[0])
        assert r["chains"][0][1]["start_sha256"] == sha256_of(tmp_path / change / "chain0" / "trial0" / "policy.pt")
        assert r["adaptation"][0]["difference"] == 0.0 and len(r["adaptation"]) == cfg.trials + 1
        held = json.loads((tmp_path / change / "held_out.json").read_text())
        seeds = [study2.HELD_OUT_SEED0 + j for j in range(cfg.held_out_trials)]
        for records in [held["frozen"], held["pid_tuned"], held["pid_retuned"], *[s for c in held["snapshots"] for s in c]]:
            assert [x["seed"] for x in records] == seeds and all(x["frames"] == cfg.held_out_frames for x in records)
        # the chains learned: their weights left the start's, and two chains from one start end apart (learning seeds)
        start = weights_of(study2.selected_policy(study2.POLICY_SET)[0])
        a, b = (weights_of(tmp_path / change / f"chain{c}" / f"trial{cfg.trials - 1}" / "policy.pt") for c in range(2))
        assert start and set(a) == set(start)
        assert any(not np.array_equal(a[k], start[k]) for k in start)
        assert any(not np.array_equal(a[k], b[k]) for k in start)
        assert (tmp_path / change / "pid_retune" / "report.md").is_file()
    report = (tmp_path / "report.md").read_text()
    assert "frozen DQN (control)" in report and "re-tuned PID" in report and "Adaptation" in report
    # a second run reuses every trial on disk (none is rewritten) and writes the same figures
    before = (tmp_path / "study2.json").read_text()
    records = sorted(tmp_path.glob("*/chain*/trial*/trial.json"))
    stamps = {p: p.stat().st_mtime_ns for p in records}
    assert study2.main(["--quick", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "study2.json").read_text())["results"] == json.loads(before)["results"]
    assert {p: p.stat().st_mtime_ns for p in records} == stamps
    # a changed start (trial 0's policy replaced) reruns the trials after it, not the ones before
    change = next(iter(MODEL_CHANGES))
    for name in ("policy.pt", "policy.pt.sha256"):  # with its checksum: the loader refuses a file that does not match
        shutil.copyfile(tmp_path / change / "chain1" / "trial0" / name, tmp_path / change / "chain0" / "trial0" / name)
    study2.run_condition(change, study2.selected_policy(study2.POLICY_SET)[0], tmp_path / change, cfg)
    assert (tmp_path / change / "chain0" / "trial1" / "trial.json").stat().st_mtime_ns != stamps[
        tmp_path / change / "chain0" / "trial1" / "trial.json"]
    assert (tmp_path / change / "chain1" / "trial1" / "trial.json").stat().st_mtime_ns == stamps[
        tmp_path / change / "chain1" / "trial1" / "trial.json"]
    # and the held-out evaluation is redone for the changed snapshots
    held = json.loads((tmp_path / change / "held_out.json").read_text())
    assert held["key"]["snapshots_sha256"][1] == sha256_of(tmp_path / change / "chain0" / "trial0" / "policy.pt")


def test_snapshots_run_their_own_policy_on_the_changed_robot():
    """The held-out seam: a snapshot list of two different policies gives two different trial sets, and the changed
    robot gives other trials than the nominal one."""
    from research.engine.trials import batched_continuing_trials

    cfg = study2.QUICK
    start = study2.selected_policy(study2.POLICY_SET)[0]
    other = study2.POLICY_SET / "seed0.pt"
    mine, theirs = study2.snapshot_records([start, other], "right_rear_flipper_failed", cfg)
    assert [r["seed"] for r in mine] == [r["seed"] for r in theirs] == study2.held_out_seeds(cfg)
    assert [r["immediate_reward_yaw"] for r in mine] != [r["immediate_reward_yaw"] for r in theirs]
    nominal = batched_continuing_trials(start, study2.HISTORY, study2.held_out_seeds(cfg), cfg.held_out_frames)
    assert [r["immediate_reward_yaw"] for r in mine] != [r["immediate_reward_yaw"] for r in nominal]


@pytest.mark.parametrize("change", list(MODEL_CHANGES))
def test_a_chain_trial_learns_on_the_batched_trainer_what_it_learns_in_process(change):
    """The study's own settings (H = 20, the selected policy loaded, its learning rate, gamma and replay size, RL
    alone, the changed robot): 400 frames on BatchedStacks and on the in-process VectorStacks store the same
    transitions and end with the same weights, to float32 rounding."""
    import torch

    from research.dqn.vector_train import BatchedStacks, VectorStacks, agent_for
    from tests.helpers import assert_float32_close

    cfg = study2.Study2Config()
    controller, config = study2.chain_stack(change, chain=1, t=0, cfg=cfg)
    start = study2.selected_policy(study2.POLICY_SET)[0]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ends = []
        for stacks in (BatchedStacks, VectorStacks):
            agent = agent_for(controller, config.dqn, start)
            vec = stacks([config], agent)
            for _ in range(400):
                vec.step()
            vec.close()
            agent.sync()
            ends.append(agent)
    finally:
        torch.set_num_threads(threads)
    a, b = ends
    n = a.memory.size
    assert n == b.memory.size >= 390 and a.updates == b.updates  # a transition per frame after the first
    before = weights_of(start)
    assert any(not np.allclose(p.detach().numpy(), before[f"q_current.{name}"])  # it learned: not equal starts
               for name, p in a.q_current.named_parameters())
    assert np.array_equal(a.memory.actions[:n], b.memory.actions[:n])
    assert_float32_close(a.memory.rewards[:n], b.memory.rewards[:n])
    for p, q in zip(a.q_current.parameters(), b.q_current.parameters()):
        assert_float32_close(p.detach().numpy(), q.detach().numpy(), ulps=256)


def test_bus_check_repeats_a_chain_trial_on_the_whole_stack(tmp_path):
    """PLAN.md section 7: a chain trial repeated on the bus (every service its own process, the DQN service learning
    online with the chain's settings on the changed robot) from the same start as the engine's trial gives the same
    on-policy reward, to float32 rounding, at this length."""
    cfg = study2.QUICK
    change = "right_rear_flipper_failed"
    study2.run_condition(change, study2.selected_policy(study2.POLICY_SET)[0], tmp_path / change, cfg)
    rows = study2.bus_check(change, tmp_path / change, cfg)
    assert [(r["chain"], r["trial"]) for r in rows] == list(study2.BUS_CHECK)
    for r in rows:
        assert r["bus"]["frames"] == r["engine"]["frames"] == cfg.trial_frames
        assert r["bus"]["reward"] == pytest.approx(r["engine"]["reward"], rel=1e-5)
    summary = json.loads((tmp_path / change / "bus_check" / "chain0-trial1" / "summary.json").read_text())
    assert "--faulty-flipper right_rear" in summary["command"] and "dqn:--replay-size --extra dqn:2000" in summary["command"]
