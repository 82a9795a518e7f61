"""The gymnasium env passes gymnasium's checker and is seeded."""

import gymnasium
import numpy as np
from gymnasium.utils.env_checker import check_env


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
