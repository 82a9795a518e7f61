"""Pure core of the DQN controller (no LCM): tracks in, yaw/pitch rate proposal out, learning online.

Per frame k with a visible target: build the history state s_k, score the previous transition with
the paper's reward r_k = mu/(|x_c|+mu) + lambda/(|y_c|+lambda), store (s_{k-1}, a_{k-1}, r_k, s_k),
pick a_k epsilon-greedily per head, and (in ``learn``, after a_k is published) learn. a_{k-1} is the
action the robot really executed (the mux's ROBOT_CMD of frame k-1, mapped to the nearest level), so
PID and random actions from the shield train the agent off-policy. Losing the target ends the chain with the lost penalty (done).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import aquatrack
from services.dqn import rate_policy
from services.dqn.config import PAPER_BEST_HISTORY, ROBOT_DQN_DEFAULTS, DqnConfig
from services.dqn.reward import RewardConfig, reward_terms
from services.dqn.state import HistoryState
from services.runtime.config import add_config_args, config_from_args, param
from services.runtime.limits import RATE_MAX_RAD_S


@dataclass(frozen=True)
class ControllerConfig:
    history: int = param(PAPER_BEST_HISTORY, "stacked steps H of (state, action) [steps] (paper compares 5, 10, 20, 30)")
    n_yaw_levels: int = param(9, "discrete yaw-rate actions [count]")
    n_pitch_levels: int = param(9, "discrete pitch-rate actions [count]")
    yaw_rate_max_rad_s: float = param(RATE_MAX_RAD_S, "yaw levels span [-max, max] [rad/s]")
    pitch_rate_max_rad_s: float = param(RATE_MAX_RAD_S, "pitch levels span [-max, max] [rad/s]")
    area_scale: float = param(0.1, "area feature = box area fraction / this [-]")
    speed_scale_m_s: float = param(1.0, "speed feature = PID speed command / this [m/s]")
    training: bool = param(True, "learn online while controlling (False: greedy evaluation)")
    stage: int = param(2, "curriculum stage reported in LEARNER_STATS (1 PID, 2 shared, 3 RL alone) [-]")


CONTROLLER_CONFIGS = (ControllerConfig, DqnConfig, RewardConfig)


def add_controller_args(parser) -> None:
    """The controller's three configs (ControllerConfig, DqnConfig, RewardConfig) as command-line flags,
    with the robot defaults; ``controller_configs`` reads them back."""
    for cls in CONTROLLER_CONFIGS:
        add_config_args(parser, cls)
    parser.set_defaults(**ROBOT_DQN_DEFAULTS)


def controller_configs(ns) -> tuple[ControllerConfig, DqnConfig, RewardConfig]:
    return tuple(config_from_args(cls, ns) for cls in CONTROLLER_CONFIGS)


def policy_meta(config: ControllerConfig) -> dict:
    """What a policy file must have been trained with to drive this controller (checked on load)."""
    return {"history": config.history, "n_yaw_levels": config.n_yaw_levels, "n_pitch_levels": config.n_pitch_levels,
            "yaw_rate_max_rad_s": config.yaw_rate_max_rad_s, "pitch_rate_max_rad_s": config.pitch_rate_max_rad_s,
            "area_scale": config.area_scale}


def levels(n: int, max_abs: float) -> np.ndarray:
    return np.linspace(-max_abs, max_abs, n)


def nearest_level(level_values: np.ndarray, rate):
    """Index of the level nearest ``rate`` (the first on a tie), for a rate or an array of rates: how an
    executed command maps to the action it stands for. Shared with the batched research stack."""
    return np.abs(level_values - np.asarray(rate)[..., None]).argmin(axis=-1)


class DqnCore:
    def __init__(self, config: ControllerConfig, dqn: DqnConfig, reward: RewardConfig, agent=None, env=0):
        """``agent``: a DoubleDqnAgent (made here when None) or anything that acts like one, such as
        the torch-free services.dqn.onnx_policy.OnnxPolicy; ``env``: this core's name in the agent's store when
        cores share one agent (its n-step chains, research.dqn.vector_train VectorStacks)."""
        self.config, self.reward_cfg, self.env = config, reward, env
        self.yaw_levels = levels(config.n_yaw_levels, config.yaw_rate_max_rad_s)
        self.pitch_levels = levels(config.n_pitch_levels, config.pitch_rate_max_rad_s)
        self.state = HistoryState(config.history, config.area_scale, config.speed_scale_m_s,
                                  max(config.yaw_rate_max_rad_s, config.pitch_rate_max_rad_s))
        if agent is None:
            from services.dqn.agent import DoubleDqnAgent  # torch: only where a trainable agent is made

            agent = DoubleDqnAgent(self.state.dim, (config.n_yaw_levels, config.n_pitch_levels), dqn)
        self.agent = agent
        self.meta = policy_meta(config)
        self.rate_max = np.array([config.yaw_rate_max_rad_s, config.pitch_rate_max_rad_s])
        self.rate_kind = agent.kind if hasattr(agent, "actions") else None
        """A rate policy's kind (services/dqn/rate_policy.py: it proposes rates, not levels), None for a DQN."""
        self._speeds: dict[int, float] = {}
        self._executed: dict[int, tuple[float, float]] = {}
        self._pid: dict[int, tuple[float, float]] = {}
        self._prev: tuple[np.ndarray, np.ndarray | None, int] | None = None  # (state, action indices, frame_seq)
        self._own = (0.0, 0.0)  # the rates this core proposed last

    # -- inputs ---------------------------------------------------------------------------------------
    def on_speed(self, msg: aquatrack.speed_cmd_t) -> None:
        if msg.valid:
            self._speeds[msg.frame_seq] = msg.speed_m_s
            self._trim(self._speeds, msg.frame_seq)

    def on_executed(self, msg: aquatrack.robot_cmd_t) -> None:
        self._executed[msg.frame_seq] = (msg.yaw_rate_rad_s, msg.pitch_rate_rad_s)
        self._trim(self._executed, msg.frame_seq)

    def on_pid(self, msg: aquatrack.rate_cmd_t) -> None:
        """The PID's rate proposal of a frame (PID_RATE), which a residual rate policy corrects."""
        self._pid[msg.frame_seq] = (msg.yaw_rate_rad_s, msg.pitch_rate_rad_s) if msg.valid else (0.0, 0.0)
        self._trim(self._pid, msg.frame_seq)

    def has_pid(self, frame_seq: int) -> bool:
        """Whether the frame's PID proposal is in (what a residual policy waits for before it acts)."""
        return frame_seq in self._pid

    @staticmethod
    def _trim(table: dict, newest: int, keep: int = 8) -> None:
        for k in [k for k in table if k < newest - keep]:
            del table[k]

    def _speed_before(self, frame_seq: int) -> float:
        earlier = [k for k in self._speeds if k < frame_seq]
        return self._speeds[max(earlier)] if earlier else 0.0

    def _executed_action(self) -> tuple[np.ndarray, float, float]:
        """Indices and rates of the action executed at the previous frame (own choice if unknown)."""
        state, actions, seq = self._prev
        if seq in self._executed or actions is None:
            yaw, pitch = self._executed.get(seq, self._own)
            return (np.array([int(nearest_level(self.yaw_levels, yaw)), int(nearest_level(self.pitch_levels, pitch))]),
                    yaw, pitch)
        return actions, float(self.yaw_levels[actions[0]]), float(self.pitch_levels[actions[1]])

    # -- step -----------------------------------------------------------------------------------------
    def step(self, tracks: aquatrack.track_list_t):
        """Returns (rate_cmd_t, learner_stats_t) for this frame. Stores the transition that the frame
        completes; the learning it makes due runs in ``learn``, after the command is out."""
        state = self.observe(tracks)
        if self.rate_kind is not None:
            return self.respond(tracks, None, None, None if state is None else self.policy_rates(state, tracks.frame_seq))
        chosen = qs = None
        if state is not None:
            chosen, qs = self.agent.act(state, self.exploration())
        return self.respond(tracks, chosen, qs)

    def policy_rates(self, state: np.ndarray, frame_seq: int) -> np.ndarray:
        """A rate policy's yaw and pitch commands [rad/s] for the frame's state (a residual's: on the frame's
        PID proposal, none yet counting as zero rates)."""
        pid = np.array([self._pid.get(frame_seq, (0.0, 0.0))])
        obs = rate_policy.observation(state[np.newaxis], pid, self.rate_kind, self.rate_max)
        return rate_policy.command_rates(self.agent.actions(obs), pid, self.rate_kind, self.agent.bound, self.rate_max)[0]

    def exploration(self) -> float:
        """The agent's own epsilon: its schedule while training, 0 in greedy evaluation."""
        return self.agent.epsilon() if self.config.training else 0.0

    def observe(self, tracks: aquatrack.track_list_t) -> np.ndarray | None:
        """First half of ``step``: stores the transition (s_{k-1}, a_{k-1}, r_k, s_k) that this frame
        completes and returns the history state s_k to act on, or None when the target is lost (the
        chain ends with the lost penalty). A vectorised trainer acts on many cores' states in one batch
        between ``observe`` and ``respond``."""
        cfg, agent = self.config, self.agent
        xc, yc, area, _ratio, confidence = tracks.target_state
        reward = sum(reward_terms(xc, yc, confidence, tracks.target_lost, self.reward_cfg))
        if tracks.target_lost:
            if self._prev is not None and cfg.training:
                actions, _, _ = self._executed_action()
                agent.store(self._prev[0], actions, reward, np.zeros_like(self._prev[0]), True, env=self.env)
            self._prev = None
            self.state.reset()
            return None
        if self._prev is None:
            prev_yaw = prev_pitch = 0.0
        else:
            actions, prev_yaw, prev_pitch = self._executed_action()
        state = self.state.push(xc, yc, area, self._speed_before(tracks.frame_seq), prev_yaw, prev_pitch)
        if self._prev is not None and cfg.training:
            agent.store(self._prev[0], actions, reward, state, False, env=self.env)
        self._prev = (state, None, tracks.frame_seq)
        return state

    def respond(self, tracks: aquatrack.track_list_t, chosen: np.ndarray | None, qs: list | None,
                rates: np.ndarray | None = None):
        """Second half of ``step``: the rate proposal for the chosen level indices, or a rate policy's ``rates``
        (None when the target is lost), and the frame's learner statistics."""
        cfg, agent = self.config, self.agent
        cmd = aquatrack.rate_cmd_t()
        cmd.utime, cmd.frame_seq, cmd.source = tracks.utime, tracks.frame_seq, aquatrack.rate_cmd_t.SOURCE_DQN
        cmd.yaw_action = cmd.pitch_action = -1
        stats = aquatrack.learner_stats_t()
        stats.utime, stats.frame_seq, stats.stage, stats.training = tracks.utime, tracks.frame_seq, cfg.stage, cfg.training
        xc, yc, _area, _ratio, confidence = tracks.target_state
        stats.reward_yaw, stats.reward_pitch = reward_terms(xc, yc, confidence, tracks.target_lost, self.reward_cfg)
        cmd.valid = chosen is not None or rates is not None
        if rates is not None:
            self._prev = (self._prev[0], None, tracks.frame_seq)
            self._own = (float(rates[0]), float(rates[1]))
            cmd.yaw_rate_rad_s, cmd.pitch_rate_rad_s = self._own
        if chosen is not None:
            self._prev = (self._prev[0], chosen, tracks.frame_seq)
            cmd.yaw_action, cmd.pitch_action = int(chosen[0]), int(chosen[1])
            cmd.yaw_rate_rad_s = float(self.yaw_levels[chosen[0]])
            cmd.pitch_rate_rad_s = float(self.pitch_levels[chosen[1]])
            cmd.q_yaw, cmd.q_pitch = qs[0].tolist(), qs[1].tolist()
            cmd.num_q_yaw, cmd.num_q_pitch = len(cmd.q_yaw), len(cmd.q_pitch)
        stats.loss = agent.last_loss if np.isfinite(agent.last_loss) else 0.0
        stats.epsilon = self.exploration()
        stats.steps, stats.updates = agent.steps, agent.updates
        return cmd, stats

    def learn(self) -> int:
        """The gradient steps due after the last ``step`` (none when not training). Called once the
        frame's command is published, so learning overlaps the robot executing it instead of delaying
        it; the next frame's action then uses the updated weights, in replay as on the bus."""
        return self.agent.learn_if_due() if self.config.training else 0
