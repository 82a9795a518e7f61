"""The batched engine as a gymnasium VectorEnv, for policy-gradient learners (issue 41): N envs of the closed
loop (research/engine/stack.py ClosedLoop), each step one frame of all of them.

The observation is the DQN's history state (H steps of x_c, y_c, area, speed command, previous yaw and pitch
rate, scaled as the controller scales them), zeros while the target is lost (the spiral search drives then and
the action is ignored, as the mux ignores an invalid DQN proposal); the action is the yaw and pitch rate, in
[-1, 1] of the rate limits (continuous) or as the DQN's rate levels (discrete, MultiDiscrete); the reward of a
step is the paper's shared reward of the next frame (the lost penalty while lost). An episode ends (terminated)
at a loss beyond recovery, where the engine restarts that env's scenario with its restart seed: gymnasium's
same-step autoreset, the returned observation the new episode's first and ``info["final_obs"]`` the zero state of
the lost target. There is no time limit (a continuing task, as the benchmark's trials). Nothing here has
equations of its own: the frame is ClosedLoop's, the decision BatchDqn.choose's.
"""
from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from research.engine.control import BatchControl, ControlConfig
from research.engine.evaluate import trial_config
from research.engine.stack import ClosedLoop
from research.engine.twin import BatchedWorld
from services.dqn.config import PAPER_BEST_HISTORY
from services.dqn.core import ControllerConfig
from services.dqn.state import FEATURES

ACTION_TYPES = ("continuous", "discrete")
OBS_BOUND = 1e3
"""The scaled features stay within a few units; the bound only says they are finite."""


class ExternalActions:
    """The DQN slot's policy when the VectorEnv's caller acts: every decision comes as BatchDqn.choose's
    ``external`` actions, so asking this policy is a mistake."""

    def q_values(self, states):
        raise RuntimeError("the VectorEnv's actions come from its caller (step(actions))")


class AquaTrackVectorEnv(gymnasium.vector.VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 8, history: int = PAPER_BEST_HISTORY, action_type: str = "continuous",
                 world=None, scenario: str = "random"):
        """``world``: one WorldParams for all envs or one per env (None: the defaults); a batch shares its diver,
        camera and oracle (research/engine/twin.py)."""
        if action_type not in ACTION_TYPES:
            raise ValueError(f"unknown action_type {action_type!r}; valid: {', '.join(ACTION_TYPES)}")
        self.num_envs, self.history, self.action_type, self.scenario = num_envs, history, action_type, scenario
        self.worlds = list(world) if isinstance(world, (list, tuple)) else [world] * num_envs
        controller = ControllerConfig(history=history)
        self.rate_max = np.array([controller.yaw_rate_max_rad_s, controller.pitch_rate_max_rad_s])
        self.single_observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(history * len(FEATURES),),
                                                   dtype=np.float32)
        self.single_action_space = (spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32) if action_type == "continuous"
                                    else spaces.MultiDiscrete([controller.n_yaw_levels, controller.n_pitch_levels]))
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.loop: ClosedLoop | None = None

    def reset(self, *, seed: int | None = None, options=None):
        """New worlds on seeds seed + i (None: 0 + i); every env's first observation."""
        super().reset(seed=seed)
        seeds = [(0 if seed is None else int(seed)) + i for i in range(self.num_envs)]
        configs = [trial_config(self.history, s, "rl_only", None, self.scenario, w) for s, w in zip(seeds, self.worlds)]
        world = BatchedWorld(self.num_envs, seeds, [c.world for c in configs], self.scenario)
        control = BatchControl(ControlConfig.from_stack(configs[0]), seeds, ExternalActions())
        self.lost_penalty = configs[0].reward.lost_penalty
        self.loop = ClosedLoop(world, control, on_lost="reset")
        _view, self.perception = self.loop.perceive()
        return self._observation(), {"target_lost": self.perception.lost.copy()}

    def _observation(self) -> np.ndarray:
        p = self.perception
        obs = np.zeros((self.num_envs, self.single_observation_space.shape[0]), np.float32)
        obs[~p.lost] = p.states
        return obs

    def step(self, actions):
        if self.loop is None:
            raise RuntimeError("reset() before step()")
        actions = np.asarray(actions)
        external = (np.clip(actions.astype(float), -1.0, 1.0) * self.rate_max if self.action_type == "continuous"
                    else actions.astype(np.int64))
        out = self.loop.act(self.perception, external)
        _view, self.perception = self.loop.perceive()
        p = self.perception
        terminated = out.lost_now.copy()
        reward = (p.reward_yaw + p.reward_pitch).astype(np.float64)
        reward[terminated] = self.lost_penalty  # the ended episode's last frame (the next frame is the new one's)
        obs = self._observation()
        info = {"target_lost": p.lost.copy(), "reward_yaw": p.reward_yaw.copy(), "reward_pitch": p.reward_pitch.copy(),
                "source": out.source.copy()}
        if terminated.any():
            info["final_obs"] = np.zeros_like(obs)
            info["_final_obs"] = terminated
        return obs, reward, terminated, np.zeros(self.num_envs, bool), info


def as_sb3(env: AquaTrackVectorEnv):
    """``env`` behind Stable-Baselines3's VecEnv interface (SB3 resets a finished env itself, as the same-step
    autoreset does; ``infos[i]["terminal_observation"]`` is the final observation), for SB3's or SBX's learners."""
    from stable_baselines3.common.vec_env import VecEnv

    class Sb3AquaTrack(VecEnv):
        def __init__(self):
            super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)
            self._seed, self._actions = None, None

        def reset(self):
            obs, _info = env.reset(seed=self._seed)
            return obs

        def seed(self, seed=None):
            self._seed = seed
            return [None if seed is None else seed + i for i in range(env.num_envs)]

        def step_async(self, actions):
            self._actions = actions

        def step_wait(self):
            obs, reward, terminated, truncated, info = env.step(self._actions)
            dones = terminated | truncated
            infos = [{} for _ in range(env.num_envs)]
            for i in np.flatnonzero(dones):
                infos[i] = {"terminal_observation": info["final_obs"][i], "TimeLimit.truncated": bool(truncated[i])}
            return obs, reward.astype(np.float32), dones, infos

        def close(self):
            env.close()

        def get_attr(self, attr_name, indices=None):
            return [getattr(env, attr_name)] * len(self._indices(indices))

        def set_attr(self, attr_name, value, indices=None):
            setattr(env, attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            return [getattr(env, method_name)(*args, **kwargs)] * len(self._indices(indices))

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._indices(indices))

        def _indices(self, indices):
            return range(env.num_envs) if indices is None else ([indices] if isinstance(indices, int) else indices)

    return Sb3AquaTrack()
