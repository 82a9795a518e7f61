"""A gymnasium env over the same physics, in process: ``gymnasium.make("AquaTrack-v0")``.

Observation: the target box state [x_c, y_c, area, visible] (x_c, y_c in [-1, 1] from the image
centre, area as a fraction of the image, visible 1 when detected this frame; when not, the last seen
values). Actions: yaw and pitch rates, discrete (MultiDiscrete of ``n_levels`` each over
[-rate_max, rate_max]) or continuous (Box). Forward speed comes from the same area PID the stack uses.
Reward: the paper's shared reward (services.dqn.reward). An episode ends when the target stays lost
for ``lost_limit`` frames (terminated) or after ``max_steps`` (truncated).
"""
from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

import aquatrack
from services.dqn.reward import RewardConfig, reward_terms
from services.pid.core import Pid, PidConfig
from sim.core import SimConfig, SimCore, WorldParams

ENV_ID = "AquaTrack-v0"


class AquaTrackEnv(gymnasium.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, scenario: str = "random", action_type: str = "discrete", n_levels: int = 5,
                 rate_max_rad_s: float = 0.5, max_steps: int = 1500, lost_limit: int = 50,
                 render_mode: str | None = None, world: WorldParams | None = None):
        if action_type not in ("discrete", "continuous"):
            raise ValueError(f"unknown action_type {action_type!r}; valid: discrete, continuous")
        world = world or WorldParams(sim=SimConfig(scenario=scenario, mode="oracle"))
        self.core = SimCore(world)
        self.render_mode = render_mode
        self.levels = np.linspace(-rate_max_rad_s, rate_max_rad_s, n_levels)
        self.rate_max = rate_max_rad_s
        self.action_type = action_type
        if action_type == "discrete":
            self.action_space = spaces.MultiDiscrete([n_levels, n_levels])
        else:
            self.action_space = spaces.Box(-rate_max_rad_s, rate_max_rad_s, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(np.array([-1, -1, 0, 0], np.float32), np.array([1, 1, 1, 1], np.float32))
        self.max_steps, self.lost_limit = max_steps, lost_limit
        self.reward_cfg = RewardConfig()
        self.pid_cfg = PidConfig()

    def _observe(self) -> np.ndarray:
        dets = self.core.outputs()["ORACLE_DETECTIONS"]
        cam = self.core.world.camera
        if dets.num_detections:
            d = max(dets.detections, key=lambda d: d.confidence)
            self._last = np.array([(d.x1 + d.x2 - cam.width_px) / cam.width_px,
                                   (d.y1 + d.y2 - cam.height_px) / cam.height_px,
                                   (d.x2 - d.x1) * (d.y2 - d.y1) / (cam.width_px * cam.height_px), 1.0], np.float32)
            self._confidence = d.confidence
        else:
            self._last[3] = 0.0
        return self._last.copy()

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        self.core.reset(seed=int(self.np_random.integers(0, 2**31 - 1)) if seed is None else seed)
        self.speed_pid = Pid(self.pid_cfg.speed_gains())
        self._last = np.zeros(4, np.float32)
        self._confidence = 0.0
        self.steps = 0
        self.lost_frames = 0
        return self._observe(), {}

    def step(self, action):
        if self.action_type == "discrete":
            yaw, pitch = self.levels[int(action[0])], self.levels[int(action[1])]
        else:
            yaw, pitch = np.clip(np.asarray(action, float), -self.rate_max, self.rate_max)
        t_s = self.core.swimmer.t_s
        c = self.pid_cfg
        speed = c.speed_base_m_s + self.speed_pid.update(c.area_setpoint - float(self._last[2]), t_s)
        cmd = aquatrack.robot_cmd_t()
        cmd.speed_m_s = float(np.clip(speed, 0.0, c.speed_max_m_s)) if self._last[3] else 0.0
        cmd.yaw_rate_rad_s, cmd.pitch_rate_rad_s = float(yaw), float(pitch)
        self.core.apply_command(cmd)
        self.core.advance()
        obs = self._observe()
        visible = bool(obs[3])
        self.lost_frames = 0 if visible else self.lost_frames + 1
        ry, rp = reward_terms(float(obs[0]), float(obs[1]), self._confidence, not visible, self.reward_cfg)
        self.steps += 1
        terminated = self.lost_frames >= self.lost_limit
        truncated = self.steps >= self.max_steps
        return obs, ry + rp, terminated, truncated, {"reward_yaw": ry, "reward_pitch": rp}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        state = self.core.swimmer.state()
        rgb, _ = self.core.camera.render(state, self.core.diver.pose, self.core.render_rng)
        return rgb

    def close(self):
        self.core.close()


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="sim.gym_env:AquaTrackEnv")
