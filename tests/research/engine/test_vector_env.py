"""The batched engine as a gymnasium VectorEnv (research/engine/vector_env.py) against the engine itself: the same
seeds and the same actions give the same frames to the bit, through losses beyond recovery and their same-step
autoresets; continuous actions are rates within the limits."""
from __future__ import annotations

import numpy as np
import pytest

from research.engine.control import BatchControl, ControlConfig
from research.engine.evaluate import trial_config
from research.engine.levels import level_world
from research.engine.stack import ClosedLoop
from research.engine.trials import per_seed_policies
from research.engine.twin import BatchedWorld
from research.engine.vector_env import AquaTrackVectorEnv
from services.dqn.config import shipped_policy

FRAMES, SEEDS = 2500, [3, 4, 5, 6]


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def engine_frames(policy, world):
    """The engine's own closed loop with the DQN deciding: per frame (source, yaw, pitch, lost, lost_now, reward)."""
    configs = [trial_config(20, s, "rl_only", None, "random", world) for s in SEEDS]
    loop = ClosedLoop(BatchedWorld(len(SEEDS), SEEDS, [c.world for c in configs], "random"),
                      BatchControl(ControlConfig.from_stack(configs[0]), SEEDS, policy), on_lost="reset")
    rows = []
    for _ in range(FRAMES + 1):
        _obs, out = loop.step()
        rows.append((out.source, out.yaw, out.pitch, out.target_lost, out.lost_now, out.reward_yaw + out.reward_pitch))
    return rows


def test_each_step_is_the_engines_frame_to_the_bit_through_autoresets():
    """C5+2 (the qualifying level, so that targets are lost beyond recovery and scenarios restart): the env acting
    with the DQN's greedy actions on its own observations is the engine with the DQN inside."""
    world = level_world("C5+2")
    policy = per_seed_policies(shipped_policy(20), SEEDS, 20)[0][0]
    ref = engine_frames(policy, world)
    env = AquaTrackVectorEnv(len(SEEDS), action_type="discrete", world=world)
    obs, info = env.reset(seed=SEEDS[0])
    assert np.array_equal(info["target_lost"], ref[0][3])
    ended = 0
    for k in range(FRAMES):
        visible = ~info["target_lost"]
        actions = np.zeros((len(SEEDS), 2), np.int64)
        if visible.any():
            qs = policy.q_values(obs[visible])
            actions[visible] = np.stack([np.asarray(q).argmax(axis=1) for q in qs], axis=1)
        obs, reward, terminated, truncated, info = env.step(actions)
        source, yaw, pitch, _lost, lost_now, _r = ref[k]
        assert np.array_equal(info["source"], source) and np.array_equal(terminated, lost_now), k
        assert np.array_equal(info["target_lost"], ref[k + 1][3]), k
        expected = np.where(lost_now, -1.0, ref[k + 1][5])
        assert np.array_equal(reward, expected), k
        assert not truncated.any()
        if terminated.any():
            ended += int(terminated.sum())
            assert np.array_equal(info["_final_obs"], terminated) and not info["final_obs"][terminated].any()
        assert obs[info["target_lost"]].sum() == 0 and env.observation_space.contains(obs)
    assert ended >= 1, "no loss beyond recovery: the autoreset was not exercised"


def test_continuous_actions_are_rates_within_the_limits_and_levels_stay_levels():
    env = AquaTrackVectorEnv(2, action_type="continuous")
    env.reset(seed=11)
    dqn = env.loops[0].control.dqn
    lost = np.array([False, True])
    _a, yaw, pitch, valid = dqn.choose(lost, None, np.array([[0.3, -0.1], [0.2, 0.2]]))
    assert yaw.tolist() == [0.3, 0.0] and pitch.tolist() == [-0.1, 0.0] and valid.tolist() == [True, False]
    _a, yaw, _p, _v = dqn.choose(np.array([False, False]), None, np.array([[99.0, 0.0], [-99.0, 0.0]]))
    assert yaw.tolist() == [dqn.config.yaw_rate_max_rad_s, -dqn.config.yaw_rate_max_rad_s]
    actions, yaw, _p, _v = dqn.choose(np.array([False, False]), None, np.array([[0, 8], [4, 4]]))
    assert yaw.tolist() == [dqn.yaw_levels[0], dqn.yaw_levels[4]] and actions.tolist() == [[0, 8], [4, 4]]
    moved = 0
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(np.array([[0.5, 0.0], [0.5, 0.0]], np.float32))
        moved += int((info["source"] == 1).sum())  # the DQN slot drove: the mux took the env's rates
        assert obs.dtype == np.float32 and reward.shape == (2,) and env.observation_space.contains(obs)
    assert moved > 100


def test_a_residual_at_zero_is_the_pid_alone_frame_for_frame():
    """kind residual, action 0: the DQN slot proposes the PID's own rates, so the runs are the engine's PID-only
    runs (the mux's pid_only mode) to the bit: the same commands, positions and losses, frame after frame; the
    observation carries the PID's rates over the rate limits after the history state."""
    world = level_world("C5+2")
    configs = [trial_config(20, s, "pid_only", None, "random", world) for s in SEEDS]
    loop = ClosedLoop(BatchedWorld(len(SEEDS), SEEDS, [c.world for c in configs], "random"),
                      BatchControl(ControlConfig.from_stack(configs[0]), SEEDS, None), on_lost="reset")
    env = AquaTrackVectorEnv(len(SEEDS), world=world, kind="residual", bound=0.25)
    obs, info = env.reset(seed=SEEDS[0])
    assert obs.shape == (len(SEEDS), 122)
    for k in range(600):
        p = env.perceptions[0]
        seen = ~p.lost
        assert np.array_equal(obs[seen, 120:], (np.column_stack([p.pid[1], p.pid[2]])[seen] / env.rate_max)
                              .astype(np.float32))
        _view, out = loop.step()
        obs, reward, terminated, _t, info = env.step(np.zeros((len(SEEDS), 2), np.float32))
        assert np.array_equal(terminated, out.lost_now), k
        assert np.array_equal(env.loops[0].world.cs.command, loop.world.cs.command), k  # what the gait follows
        assert np.array_equal(env.loops[0].world.cs.position, loop.world.cs.position), k
        assert (info["source"][~out.target_lost] == 1).all(), k  # the DQN slot (the residual) drove


def test_the_pid_input_is_zero_where_the_pids_proposal_is_invalid():
    from types import SimpleNamespace

    from research.engine.control import pid_rates

    p = SimpleNamespace(pid=(np.zeros(2), np.array([0.2, 0.3]), np.array([-0.1, 0.4]), np.array([True, False])))
    assert pid_rates(p).tolist() == [[0.2, -0.1], [0.0, 0.0]]


def test_envs_at_two_levels_each_run_their_levels_engine():
    """levels L0 and C5+2: env i at level i mod 2, each level's envs the engine's loop on their seeds at that level
    (greedy DQN, the same frames)."""
    policy = per_seed_policies(shipped_policy(20), SEEDS, 20)[0][0]
    env = AquaTrackVectorEnv(len(SEEDS), action_type="discrete", levels=("L0", "C5+2"))
    assert env.groups == [[0, 2], [1, 3]]
    obs, info = env.reset(seed=SEEDS[0])
    loops = []
    for rows, level in zip(env.groups, ("L0", "C5+2")):
        seeds = [SEEDS[i] for i in rows]
        configs = [trial_config(20, s, "rl_only", None, "random", level_world(level)) for s in seeds]
        loops.append(ClosedLoop(BatchedWorld(len(seeds), seeds, [c.world for c in configs], "random"),
                                BatchControl(ControlConfig.from_stack(configs[0]), seeds, policy), on_lost="reset"))
    for k in range(400):
        visible = ~info["target_lost"]
        actions = np.zeros((len(SEEDS), 2), np.int64)
        if visible.any():
            actions[visible] = np.stack([q.argmax(axis=1) for q in policy.q_values(obs[visible])], axis=1)
        obs, reward, terminated, _t, info = env.step(actions)
        for rows, loop in zip(env.groups, loops):
            _view, out = loop.step()
            assert np.array_equal(info["source"][rows], out.source) and np.array_equal(terminated[rows], out.lost_now), k


def test_stable_baselines3_learns_through_the_adapter():
    """SB3's PPO on as_sb3 (4 envs, 2 rollouts of 64 frames each): its own VecEnv checks pass and a finished
    env hands over its terminal observation."""
    from stable_baselines3 import PPO

    from research.engine.vector_env import as_sb3

    vec = as_sb3(AquaTrackVectorEnv(4, world=level_world("C5+2")))
    model = PPO("MlpPolicy", vec, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=512)
    assert model.num_timesteps == 512
    vec.seed(3)
    obs = vec.reset()
    assert obs.shape == (4, 120)
    vec.step_async(np.zeros((4, 2), np.float32))
    obs, rewards, dones, infos = vec.step_wait()
    assert rewards.dtype == np.float32 and len(infos) == 4 and not dones.any()
