"""The trainer on the batched engine (research.dqn.vector_train BatchedStacks: BatchedWorld and a training
BatchControl) against the trainer on N in-process stacks of the service cores (VectorStacks: PyBullet
SimCore, DqnCore, MuxCore, ...): from the same seeds and initial weights both store the same transitions
and end with the same weights, to float32 rounding.

Exploration needs no forcing: the mux's random actions draw from each env's generator seeded as MuxCore's,
and the agent's epsilon draws come from the agent's own generator in one ``act_batch`` call per frame over
the acting envs in env order on both sides, so equal states give equal draws."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from research.dqn.vector_train import BatchedStacks, TrainerConfig, VectorStacks, agent_for, stage_configs, train
from services.dqn.agent import DqnConfig
from services.dqn.config import ROBOT_DQN_DEFAULTS
from services.dqn.core import ControllerConfig
from services.mux.core import MuxConfig
from tests.helpers import assert_float32_close

FIELDS = ("states", "actions", "rewards", "next_states", "dones")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def memory(agent) -> dict:
    n = agent.memory.size
    return {k: getattr(agent.memory, k)[:n] for k in FIELDS}


def weights(agent) -> list[np.ndarray]:
    return [p.detach().numpy().copy() for p in (*agent.q_current.parameters(), *agent.q_target.parameters())]


def run(stacks_class, configs, controller, dqn, steps: int):
    agent = agent_for(controller, dqn, None)  # DqnConfig.seed: the same initial weights and generators
    vec = stacks_class(configs, agent)
    for _ in range(steps):
        vec.step()
    vec.close()
    agent.sync()
    return agent, vec


@pytest.mark.parametrize("mode, change", [("shared", None), ("rl_only", None),
                                          ("rl_only", "damping_x3_negative_buoyancy"), ("rl_only", "right_rear_flipper_failed")])
def test_batched_trainer_stores_and_learns_what_the_in_process_trainer_does(mode, change):
    """4 envs x 300 frames, learning from frame 200 at the paper's schedule (one step of batch 50 per
    frame), epsilon from the robot schedule (0.2 ->), a 20-frame lost limit so that envs are lost beyond
    recovery and restart: transitions (done ones included) and the final current and target weights agree;
    also on study 2's changed robots (research/engine/model_changes.py), where its chains learn."""
    from research.engine.model_changes import changed_world

    controller = ControllerConfig(history=5, training=True, stage=2 if mode == "shared" else 3)
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_rate": 1e-3, "seed": 3})
    mux = MuxConfig(mode=mode, outer_margin_decay_frames=300 if mode == "shared" else 0)
    cfg = TrainerConfig(envs=4, seed=2)
    configs = [dataclasses.replace(c, lost_limit_frames=20, world=changed_world(c.world, change))
               for c in stage_configs(cfg, 2, controller, dqn, mux)]
    assert_same_training(mode, configs, controller, dqn)


def test_batched_trainer_equals_the_in_process_one_with_a_weak_half_and_the_confidence_term(tmp_path):
    """Study 3's condition (results/study3/PLAN.md): the left half fogged, the oracle drawing from a weakness
    table (fogged views missed 45% of the time at confidence 0.35), the confidence term in the reward: the
    same transitions and weights on both engines."""
    import json

    from services.dqn.reward import RewardConfig
    from services.runtime.config import replace

    cells = [{"fog": fog, "turbidity": 0.0, "distance_m": [lo, hi], "miss_rate": 0.45 if fog else 0.01,
              "mean_confidence": 0.35 if fog else 0.9} for fog in (False, True) for lo, hi in ((1.6, 3.5), (3.5, 8.0))]
    table = tmp_path / "weak.json"
    table.write_text(json.dumps({"distance_edges_m": [1.6, 3.5, 8.0], "turbidities": [0.0], "cells": cells}))
    controller = ControllerConfig(history=5, training=True, stage=3)
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_rate": 1e-3, "seed": 3})
    configs = [dataclasses.replace(c, lost_limit_frames=20, reward=RewardConfig(confidence_weight=1.0),
                                   world=dataclasses.replace(c.world,
                                                             camera=replace(c.world.camera, fog_region="left_half"),
                                                             oracle=replace(c.world.oracle, calibration_file=str(table))))
               for c in stage_configs(TrainerConfig(envs=4, seed=2), 3, controller, dqn, MuxConfig(mode="rl_only"))]
    agent, vec = assert_same_training("rl_only", configs, controller, dqn)
    rewards = memory(agent)["rewards"]
    assert rewards.max() > 1.0 + 0.5 * 0.35  # the confidence term was paid (centring alone gives at most 1 per axis)


def assert_same_training(mode: str, configs, controller, dqn):
    """Runs both engines 300 frames from the same start; asserts equal transitions, episodes and weights;
    returns the in-process agent and stacks."""
    start = weights(agent_for(controller, dqn, None))
    batched, batched_vec = run(BatchedStacks, configs, controller, dqn, 300)
    inprocess, inprocess_vec = run(VectorStacks, configs, controller, dqn, 300)
    batched_episodes, inprocess_episodes = batched_vec.episodes, inprocess_vec.episodes
    sources = sum(np.array(e["sources"]) for e in batched_episodes) + batched_vec.control.metrics.sources.sum(axis=0)
    a, b = memory(batched), memory(inprocess)
    print(f"{mode}: {len(b['rewards'])} transitions, {int(b['dones'].sum())} done, {inprocess.updates} updates, "
          f"{len(inprocess_episodes)} episodes; epsilon at the end {inprocess.epsilon():.3f}; frames per mux source "
          f"(stop, dqn, pid, spiral, random) {sources.tolist()}")
    assert len(a["rewards"]) == len(b["rewards"]) > 900
    assert sources[1] > 0 and sources[3] > 0  # the DQN drove, the target was lost and searched for
    if mode == "shared":
        assert sources[2] > 0 and sources[4] > 0  # the PID drove and the mux explored
    else:
        assert b["dones"].sum() >= 4 and len(inprocess_episodes) >= 2  # chains ended, envs restarted
    assert np.array_equal(a["actions"], b["actions"]) and np.array_equal(a["dones"], b["dones"])
    for k in ("states", "rewards", "next_states"):
        assert_float32_close(a[k], b[k])
    assert [(e["stack"], e["first_frame"], e["tracking_length"]) for e in batched_episodes] == \
        [(e["stack"], e["first_frame"], e["tracking_length"]) for e in inprocess_episodes]
    assert batched.steps == inprocess.steps and batched.updates == inprocess.updates > 800
    moved = max(float(np.abs(w - w0).max()) for w, w0 in zip(weights(inprocess), start))
    assert moved > 1e-3  # the weights learned: equal ends are not equal starts
    gaps = [float(np.abs(w - v).max() / np.abs(v).max()) for w, v in zip(weights(batched), weights(inprocess))]
    print(f"largest weight gap {max(gaps):.3g} of the tensor's largest |weight|; weights moved up to {moved:.3g}")
    for w, v in zip(weights(batched), weights(inprocess)):
        assert_float32_close(w, v, ulps=256)
    return inprocess, inprocess_vec


def test_the_curriculum_on_either_engine_gives_the_same_checkpoints(tmp_path):
    """research.dqn.vector_train.train end to end (stage 1 PID data set, pre-training, shared control, the DQN
    alone) with --train-engine batched and inprocess: the same frames, updates, episodes and weights of every
    checkpoint."""
    controller = ControllerConfig(history=5, training=False)
    checkpoints = ("pretrained.pt", "stage2.pt", "stage3.pt")
    runs = {}
    for engine in ("batched", "inprocess"):
        cfg = TrainerConfig(history=5, envs=3, seed=1, learning_rate=1e-3, stage1_frames=300, pretrain_steps=50,
                            stage2_frames=600, stage3_frames=600, train_engine=engine)
        report = train(cfg, tmp_path / engine)
        agents = [agent_for(controller, DqnConfig(**ROBOT_DQN_DEFAULTS), tmp_path / engine / c) for c in checkpoints]
        csv = tmp_path / engine / "episodes.csv"  # written when an episode ended (none at these lengths, so far)
        runs[engine] = (report, agents, csv.read_text() if csv.is_file() else "")
    (report, agents, episodes), (report_ip, agents_ip, episodes_ip) = runs["batched"], runs["inprocess"]
    for stage in ("stage1", "stage2", "stage3"):
        for key in ("frames", "updates", "episodes", "mean_episode_tracking_length"):
            assert report[stage][key] == report_ip[stage][key], (stage, key)
    assert report["stage3"]["updates"] > 500 and report["stage1"]["frames"] == 300
    assert episodes == episodes_ip
    for a, b in zip(agents, agents_ip):
        assert a.steps == b.steps and a.updates == b.updates
        for w, v in zip(weights(a), weights(b)):
            assert_float32_close(w, v, ulps=256)


def test_tensorboard_needs_the_in_process_engine(tmp_path, capsys):
    from research.dqn.vector_train import main

    assert main(["--out", str(tmp_path), "--tensorboard"]) == 2
    assert "--train-engine inprocess" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # refused before any stage ran


def test_training_stacks_take_the_levels_in_turn():
    """--levels L0 C5+2: stack i at level i mod 2, the scenario seeds as without levels."""
    from research.engine.levels import level_world
    from sim.core import WorldParams

    controller, dqn = ControllerConfig(history=5, training=True, stage=3), DqnConfig(**ROBOT_DQN_DEFAULTS)
    plain = stage_configs(TrainerConfig(envs=4, seed=2), 3, controller, dqn, MuxConfig(mode="rl_only"))
    mixed = stage_configs(TrainerConfig(envs=4, seed=2, levels=("L0", "C5+2")), 3, controller, dqn,
                          MuxConfig(mode="rl_only"))
    for i, (a, b) in enumerate(zip(plain, mixed)):
        assert a.world.sim.seed == b.world.sim.seed
        expected = level_world(("L0", "C5+2")[i % 2], WorldParams())
        assert dataclasses.replace(b.world, sim=expected.sim) == expected
    assert mixed[1].world.swimmer.transport_delay_s == 0.9 and mixed[0].world.swimmer.transport_delay_s != 0.9


def test_stacks_at_two_levels_step_as_one_batch_per_level():
    """LevelBatches (L0 and C5+2 in turn, the PID driving, nothing learned): each level's stacks run as that
    level's BatchedStacks alone, with the stacks' own indices in the episodes and the lost flags."""
    from research.dqn.vector_train import STAGE1_NO_LEARNING, LevelBatches, stacks_for
    from research.gains import pre_search_pid

    controller = ControllerConfig(history=5, training=True, stage=1)
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_starts": STAGE1_NO_LEARNING, "replay_size": 10_000})
    cfg = TrainerConfig(envs=4, seed=2, levels=("L0", "C5+2"))
    configs = [dataclasses.replace(c, lost_limit_frames=20)
               for c in stage_configs(cfg, 1, controller, dqn, MuxConfig(mode="pid_only"), pre_search_pid(random_setpoints=True))]
    agent = agent_for(controller, dqn, None)
    mixed = stacks_for("batched", configs, agent, learn=False)
    assert isinstance(mixed, LevelBatches) and mixed.groups == [[0, 2], [1, 3]]
    lost = []
    for _ in range(400):
        mixed.step()
        lost.append(mixed.last_lost.copy())
    lost = np.array(lost)
    alone_rewards = []
    for rows in mixed.groups:
        alone_agent = agent_for(controller, dqn, None)
        alone = BatchedStacks([configs[i] for i in rows], alone_agent)
        alone_lost = []
        for _ in range(400):
            alone.step()
            alone_lost.append(alone.last_lost.copy())
        assert np.array_equal(np.array(alone_lost), lost[:, rows])
        assert [(rows[e["stack"]], e["first_frame"], e["tracking_length"]) for e in alone.episodes] == \
            [(e["stack"], e["first_frame"], e["tracking_length"]) for e in mixed.episodes if e["stack"] in rows]
        alone_rewards.append(memory(alone_agent)["rewards"])
    assert mixed.frames == 1600 and len(mixed.episodes) >= 1
    assert np.array_equal(np.sort(memory(agent)["rewards"]), np.sort(np.concatenate(alone_rewards)))
    assert not np.array_equal(lost[:, 0], lost[:, 1])  # the two levels are different worlds


def test_stage_3_stops_at_the_budget(tmp_path):
    """--budget-frames: stages 1 and 2 (300 + 600 frames) and two blocks of 300 training frames with their
    validation (10 trials x 100 frames each) fit 3,500 frames, a third block does not: stage 3 stops there."""
    cfg = TrainerConfig(history=5, envs=3, seed=1, learning_rate=1e-3, stage1_frames=300, pretrain_steps=20,
                        stage2_frames=600, stage3_frames=30_000, stage3_block_frames=300, patience=10,
                        plateau_validation_frames=100, budget_frames=3_500)
    s3 = train(cfg, tmp_path)["stage3"]
    assert s3["stopped"] == "budget" and len(s3["blocks"]) == 2 and s3["frames"] == 600
    assert 300 + 600 + s3["frames"] + s3["validation_frames"] == 3_500
    with pytest.raises(ValueError, match="leaves no stage-3 block"):
        train(dataclasses.replace(cfg, budget_frames=2_000), tmp_path / "poor")


def three_step_by_hand(one_step: dict, gamma: float) -> set:
    """The 3-step transitions of a store of one-step ones (several envs interleaved), computed directly: each
    transition's successor is the one whose state is its next state; a chain ends at done; a window the run
    ended inside is not stored yet."""
    rows = range(len(one_step["rewards"]))
    successor = {one_step["states"][k].tobytes(): k for k in rows}
    out = set()
    for k in rows:
        ret, discount, j = 0.0, 1.0, k
        for m in range(3):
            ret += discount * float(one_step["rewards"][j])
            discount *= gamma
            done = bool(one_step["dones"][j])
            if done or m == 2:
                out.add((one_step["states"][k].tobytes(), tuple(one_step["actions"][k]), round(ret, 4),
                         one_step["next_states"][j].tobytes(), done))
                break
            j = successor.get(one_step["next_states"][j].tobytes())
            if j is None:
                break
    return out


def test_the_trainers_stacks_store_the_3_step_returns_of_their_one_step_transitions():
    """Four stacks at L0 and C5+2 in turn (LevelBatches: two batches, one agent), the stage-1 teacher driving (so
    the runs are the same whatever the DQN stores), short loss limits so that chains end: the 3-step store is
    the one-step store's 3-step returns, env by env."""
    from research.dqn.vector_train import STAGE1_NO_LEARNING, LevelBatches, stacks_for
    from research.gains import pre_search_pid

    controller = ControllerConfig(history=5, training=True, stage=1)
    stores = {}
    for n_step in (1, 3):
        dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_starts": STAGE1_NO_LEARNING, "replay_size": 10_000,
                           "n_step": n_step})
        configs = [dataclasses.replace(c, lost_limit_frames=20) for c in
                   stage_configs(TrainerConfig(envs=4, seed=4, levels=("L0", "C5+2")), 1, controller, dqn,
                                 MuxConfig(mode="pid_only"), pre_search_pid(random_setpoints=True))]
        agent = agent_for(controller, dqn, None)
        stacks = stacks_for("batched", configs, agent, learn=False)
        assert isinstance(stacks, LevelBatches)
        for _ in range(600):
            stacks.step()
        stores[n_step] = memory(agent)
        if n_step == 3:
            assert agent.n_step.broken_chains == 0
    one, three = stores[1], stores[3]
    assert one["dones"].sum() >= 2  # chains ended, so the end-of-chain returns are tested too
    got = {(three["states"][k].tobytes(), tuple(three["actions"][k]), round(float(three["rewards"][k]), 4),
            three["next_states"][k].tobytes(), bool(three["dones"][k])) for k in range(len(three["rewards"]))}
    assert got == three_step_by_hand(one, ROBOT_DQN_DEFAULTS["gamma"])
    assert len(three["rewards"]) == len(one["rewards"]) - 8  # each env's last 2 steps still wait for their third


def test_a_polyak_averaged_checkpoint_acts_with_the_average_by_hand(tmp_path):
    """window 4: after steps that set the net to 1 then 3, the average of a net at 0 is 0.25, then
    0.25 + (3 - 0.25) / 4; the saved checkpoint acts with it, the agent keeps its own net."""
    from research.dqn.vector_train import PolyakAverage
    from services.dqn.agent import DoubleDqnAgent

    agent = DoubleDqnAgent(2, (3, 2), DqnConfig(hidden_sizes=(4,)))
    with torch.no_grad():
        for p in agent.current_params:
            p.zero_()
    values = iter([1.0, 3.0])

    def step(_memory, _batch):
        with torch.no_grad():
            value = next(values)
            for p in agent.current_params:
                p.fill_(value)
        return 0.0

    agent.update = step
    average = PolyakAverage(agent, 4)
    agent.update(agent.memory, 1)
    agent.update(agent.memory, 1)
    expected = 0.25 + (3.0 - 0.25) / 4
    average.save(tmp_path / "avg.pt", meta={"history": 1})
    saved = DoubleDqnAgent(2, (3, 2), DqnConfig(hidden_sizes=(4,)))
    meta = saved.load(tmp_path / "avg.pt")
    assert meta["acting_net"] == "polyak average, window 4"
    for p in saved.current_params:
        assert torch.allclose(p, torch.full_like(p, expected))
    for p in agent.current_params:
        assert torch.equal(p, torch.full_like(p, 3.0))


def test_the_teacher_is_the_pre_search_pid_or_the_installed_one():
    from research.gains import PRE_SEARCH_GAINS
    from services.pid.core import TUNED_GAINS

    controller, dqn = ControllerConfig(history=5, training=True, stage=2), DqnConfig(**ROBOT_DQN_DEFAULTS)
    for teacher, gains in (("pre-search", PRE_SEARCH_GAINS), ("installed", TUNED_GAINS)):
        (cfg,) = stage_configs(TrainerConfig(envs=1, teacher=teacher), 2, controller, dqn, MuxConfig(mode="shared"))
        assert {k: getattr(cfg.pid, k) for k in gains} == gains
    assert PRE_SEARCH_GAINS != {k: TUNED_GAINS[k] for k in PRE_SEARCH_GAINS}


def test_averaged_checkpoints_need_blocks(tmp_path):
    from research.dqn.vector_train import BudgetError

    with pytest.raises(BudgetError, match="needs --stage3-block-frames"):
        train(TrainerConfig(polyak_window_updates=100), tmp_path)


def test_the_in_process_trainers_cores_keep_their_own_n_step_chains():
    """VectorStacks: N DqnCores sharing one agent, 3-step returns: every core's chain its own (none broken), so the
    replay fills as the one-step one does, less each chain's last two steps."""
    from research.dqn.vector_train import STAGE1_NO_LEARNING, stack_config
    from research.gains import pre_search_pid

    controller = ControllerConfig(history=5, training=True, stage=1)
    sizes = {}
    for n_step in (1, 3):
        dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_starts": STAGE1_NO_LEARNING, "replay_size": 10_000,
                           "n_step": n_step})
        configs = [stack_config(controller, dqn, MuxConfig(mode="pid_only"), pre_search_pid(random_setpoints=True),
                                "random", 60 + i) for i in range(2)]
        agent = agent_for(controller, dqn, None)
        vec = VectorStacks(configs, agent, learn=False)
        for _ in range(150):
            vec.step()
        vec.close()
        sizes[n_step] = agent.memory.size
        if n_step == 3:
            assert agent.n_step.broken_chains == 0
    assert sizes[3] == sizes[1] - 4 > 200
