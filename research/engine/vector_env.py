"""The batched engine as a gymnasium VectorEnv, for policy-gradient learners (issue 41): N envs of the closed
loop (research/engine/stack.py ClosedLoop), each step one frame of all of them.

The observation is what a rate policy sees (services/dqn/rate_policy.py): the DQN's history state (H steps of
x_c, y_c, area, speed command, previous yaw and pitch rate, scaled as the controller scales them), and for a
residual policy the PID's rate proposals of the frame; zeros while the target is lost (the spiral search drives
then and the action is ignored, as the mux ignores an invalid DQN proposal). The action is the yaw and pitch
rate in [-1, 1] of the rate limits (continuous, ``kind`` "direct"), a correction of at most ``bound`` of the rate
limits added to the PID's rates ("residual"), or the DQN's rate levels (discrete, MultiDiscrete); the reward of
a step is the paper's shared reward of the next frame (the lost penalty while lost). An episode ends
(terminated) at a loss beyond recovery, where the engine restarts that env's scenario with its restart seed:
gymnasium's same-step autoreset, the returned observation the new episode's first and ``info["final_obs"]`` the
zero state of the lost target. There is no time limit (a continuing task, as the benchmark's trials). With
``levels``, env i runs at level i mod len(levels), each level's envs one batch of the engine (a batch shares
its diver, camera and oracle). Nothing here has equations of its own: the frame is ClosedLoop's, the decision
BatchDqn.choose's, the observation and the action's meaning rate_policy's.
"""
from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from research.engine.control import BatchControl, ControlConfig, pid_rates
from research.engine.evaluate import trial_config
from research.engine.levels import level_world
from research.engine.stack import ClosedLoop
from research.engine.twin import BatchedWorld
from services.dqn import rate_policy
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
                 world=None, scenario: str = "random", levels: tuple[str, ...] | None = None, kind: str = "direct",
                 bound: float = 0.0):
        """``world``: one WorldParams for all envs or one per env (None: the defaults), or ``levels`` (names of
        research/engine/levels.py, env i at level i mod len); ``kind`` and ``bound``: rate_policy's, for
        continuous actions."""
        if action_type not in ACTION_TYPES:
            raise ValueError(f"unknown action_type {action_type!r}; valid: {', '.join(ACTION_TYPES)}")
        if kind not in rate_policy.KINDS or (kind == "residual" and action_type != "continuous"):
            raise ValueError(f"kind {kind!r}: one of {', '.join(rate_policy.KINDS)} (residual: continuous actions)")
        self.num_envs, self.history, self.action_type, self.scenario = num_envs, history, action_type, scenario
        self.kind, self.bound = kind, float(bound)
        if levels:
            self.worlds = [level_world(levels[i % len(levels)]) for i in range(num_envs)]
        else:
            self.worlds = list(world) if isinstance(world, (list, tuple)) else [world] * num_envs
        self.groups: list[list[int]] = []
        for i, w in enumerate(self.worlds):
            group = next((g for g in self.groups if self.worlds[g[0]] == w), None)
            self.groups.append([i]) if group is None else group.append(i)
        controller = ControllerConfig(history=history)
        self.rate_max = np.array([controller.yaw_rate_max_rad_s, controller.pitch_rate_max_rad_s])
        dim = rate_policy.observation_dim(history, len(FEATURES), kind)
        self.single_observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(dim,), dtype=np.float32)
        self.single_action_space = (spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32) if action_type == "continuous"
                                    else spaces.MultiDiscrete([controller.n_yaw_levels, controller.n_pitch_levels]))
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.loops: list[ClosedLoop] = []

    def reset(self, *, seed: int | None = None, options=None):
        """New worlds on seeds seed + i (None: 0 + i); every env's first observation."""
        super().reset(seed=seed)
        seeds = [(0 if seed is None else int(seed)) + i for i in range(self.num_envs)]
        self.loops, self.perceptions = [], []
        for rows in self.groups:
            configs = [trial_config(self.history, seeds[i], "rl_only", None, self.scenario, self.worlds[i]) for i in rows]
            world = BatchedWorld(len(rows), [seeds[i] for i in rows], [c.world for c in configs], self.scenario)
            control = BatchControl(ControlConfig.from_stack(configs[0]), [seeds[i] for i in rows], ExternalActions())
            self.lost_penalty = configs[0].reward.lost_penalty
            self.loops.append(ClosedLoop(world, control, on_lost="reset"))
            self.perceptions.append(self.loops[-1].perceive()[1])
        return self._observation(), {"target_lost": self._gather(lambda p: p.lost)}

    def _gather(self, part) -> np.ndarray:
        """A per-env array of the groups' perceptions (``part`` of each), in env order."""
        values = [part(p) for p in self.perceptions]
        out = np.empty((self.num_envs, *values[0].shape[1:]), values[0].dtype)
        for rows, v in zip(self.groups, values):
            out[rows] = v
        return out

    def _observation(self) -> np.ndarray:
        obs = np.zeros((self.num_envs, self.single_observation_space.shape[0]), np.float32)
        for rows, p in zip(self.groups, self.perceptions):
            seen = np.asarray(rows)[~p.lost]
            obs[seen] = rate_policy.observation(p.states, pid_rates(p)[~p.lost], self.kind, self.rate_max)
        return obs

    def step(self, actions):
        if not self.loops:
            raise RuntimeError("reset() before step()")
        actions = np.asarray(actions)
        terminated, source = np.zeros(self.num_envs, bool), np.zeros(self.num_envs, np.int64)
        for g, (rows, loop) in enumerate(zip(self.groups, self.loops)):
            p = self.perceptions[g]
            external = (rate_policy.command_rates(actions[rows], pid_rates(p), self.kind, self.bound, self.rate_max)
                        if self.action_type == "continuous" else actions[rows].astype(np.int64))
            out = loop.act(p, external)
            terminated[rows], source[rows] = out.lost_now, out.source
            self.perceptions[g] = loop.perceive()[1]
        reward_yaw, reward_pitch = self._gather(lambda p: p.reward_yaw), self._gather(lambda p: p.reward_pitch)
        reward = (reward_yaw + reward_pitch).astype(np.float64)
        reward[terminated] = self.lost_penalty  # the ended episode's last frame (the next frame is the new one's)
        obs = self._observation()
        info = {"target_lost": self._gather(lambda p: p.lost), "reward_yaw": reward_yaw, "reward_pitch": reward_pitch,
                "source": source}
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
