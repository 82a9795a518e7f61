"""The project's task as a gymnasium env, for standard RL libraries: ``gymnasium.make("AquaTrack-v0")``.

The env is the whole in-process stack (research.harness.inprocess: simulator, detector + SORT, PID
speed, spiral search, mux in rl_only mode) seen as the DQN sees it: the observation is the DqnCore's
history state (H steps of x_c, y_c, area, speed command, previous yaw and pitch rate, scaled as the
controller scales them), the action is the DQN's pair of rate levels, either as one Discrete index
(yaw level * n_pitch + pitch level, for SB3's DQN) or as MultiDiscrete [n_yaw, n_pitch] (for PPO),
and the reward of a step is the paper's shared reward of the next frame, as the controller stores it.
Losing the target ends the episode (terminated, the lost penalty), as it ends the controller's chain;
the next ``reset()`` without a seed lets the spiral search re-acquire in the same world (a target lost
beyond recovery restarts the scenario, as the launcher's ``--on-lost reset``); ``reset(seed=S)`` starts
a new world with seed S. ``max_steps`` agent steps truncate an episode.
"""
from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from research.harness.inprocess import InProcessStack, StackConfig
from services.dqn.core import ControllerConfig, DqnCore
from services.dqn.reward import reward_terms
from services.dqn.state import FEATURES
from services.launcher.lost_target import lost_beyond_recovery_now, reset_seed
from services.launcher.metrics import TrialMetrics
from services.mux.core import MuxConfig
from services.runtime import channels as ch
from services.runtime.channels import TRIAL_FRAMES
from sim.core import SimConfig, WorldParams
from sim.diver import DEFAULT_SCENARIO

ENV_ID = "AquaTrack-v0"
OBS_BOUND = 1e3


def stack_config(scenario: str, seed: int, history: int) -> StackConfig:
    return StackConfig(world=WorldParams(sim=SimConfig(scenario=scenario, seed=seed)),
                       controller=ControllerConfig(history=history, training=False),
                       mux=MuxConfig(mode="rl_only", seed=seed))


class AquaTrackEnv(gymnasium.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": ch.FRAME_RATE_HZ}

    def __init__(self, scenario: str = DEFAULT_SCENARIO, history: int = ControllerConfig.history, action_type: str = "discrete",
                 max_steps: int = TRIAL_FRAMES, render_mode: str | None = None):
        if action_type not in ("discrete", "multidiscrete"):
            raise ValueError(f"unknown action_type {action_type!r}; valid: discrete, multidiscrete")
        self.scenario, self.history, self.action_type = scenario, history, action_type
        self.max_steps, self.render_mode = max_steps, render_mode
        controller = ControllerConfig(history=history)
        self.n_levels = (controller.n_yaw_levels, controller.n_pitch_levels)
        self.action_space = (spaces.Discrete(self.n_levels[0] * self.n_levels[1]) if action_type == "discrete"
                             else spaces.MultiDiscrete(list(self.n_levels)))
        dim = history * len(FEATURES)
        # the scaled features stay within a few units; the bound only says they are finite
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(dim,), dtype=np.float32)
        self.stack: InProcessStack | None = None
        self._seed = 0

    # -- the stack --------------------------------------------------------------------------------------
    def _new_world(self, seed: int) -> None:
        if self.stack is not None:
            self.stack.close()
        cfg = stack_config(self.scenario, seed, self.history)
        self.stack = InProcessStack(cfg, DqnCore(cfg.controller, cfg.dqn, cfg.reward))
        self._seed, self._resets = seed, 0
        self._trial = TrialMetrics(lost_limit_frames=cfg.lost_limit_frames)

    def _advance(self, rate) -> None:
        """Executes ``rate`` (None: the spiral search drives) and perceives the next frame."""
        stack = self.stack
        stack.actuate(self._tracks, rate)
        self._trial.on_tracks(self._tracks)
        if lost_beyond_recovery_now(self._trial):
            stack.sim.reset(reset_seed(self._seed, self._resets))
            self._resets += 1
            self._trial = TrialMetrics(lost_limit_frames=self._trial.lost_limit_frames)
        self._tracks = stack.perceive()

    def _levels(self, action) -> np.ndarray:
        if self.action_type == "discrete":
            return np.array(divmod(int(action), self.n_levels[1]))
        return np.asarray(action, dtype=np.int64)

    # -- gymnasium ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None or self.stack is None:
            self._new_world(0 if seed is None else int(seed))
            self._tracks = self.stack.perceive()
            self._state = self.stack.dqn.observe(self._tracks)
        while self._state is None:  # target lost: the spiral search drives until it is seen again
            self._advance(self.stack.dqn.respond(self._tracks, None, None)[0])
            self._state = self.stack.dqn.observe(self._tracks)
        self.steps = 0
        return self._state.copy(), {}

    def step(self, action):
        zeros = [np.zeros(n, np.float32) for n in self.n_levels]
        rate, _stats = self.stack.dqn.respond(self._tracks, self._levels(action), zeros)
        self._advance(rate)
        t = self._tracks
        xc, yc, _area, _ratio, conf = t.target_state
        r_yaw, r_pitch = reward_terms(xc, yc, conf, t.target_lost, self.stack.cfg.reward)
        self._state = self.stack.dqn.observe(t)  # None: lost, the chain ends here
        self.steps += 1
        terminated = self._state is None
        truncated = not terminated and self.steps >= self.max_steps
        obs = np.zeros(self.observation_space.shape, np.float32) if terminated else self._state.copy()
        return obs, r_yaw + r_pitch, terminated, truncated, {"reward_yaw": r_yaw, "reward_pitch": r_pitch}

    def render(self):
        if self.render_mode != "rgb_array" or self.stack is None:
            return None
        sim = self.stack.sim
        rgb, _ = sim.camera.render(sim.swimmer.state(), sim.diver.pose, sim.render_rng)
        return rgb

    def close(self):
        if self.stack is not None:
            self.stack.close()
            self.stack = None


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="research.harness.gym_env:AquaTrackEnv")
