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
    dqn = env.loop.control.dqn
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
