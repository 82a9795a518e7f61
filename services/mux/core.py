"""Pure core of the shield/mux (no LCM).

Policy per frame (the frame's TRACKS message triggers it):
- target lost -> spiral search (stop if the spiral has no fresh output);
- pid_only -> PID;
- shared -> in the outer region (within margin m of the image border, m scheduled from 20% down to 0)
  the PID drives, and there with probability 0.3 a uniformly random action explores; inside, the DQN;
- rl_only -> DQN.
Fallback when the chosen input is not fresh (not for this frame, invalid, or dead): DQN -> PID -> stop.
Safety: box area over the maximum (too close) -> speed 0; depth over the maximum -> rise (heave up,
speed 0, pitch 0). Every output is saturated and rate-limited; a non-finite value never leaves.
Freshness is judged on message frame numbers and utime, never the wall clock, so replays repeat.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import aquatrack
from services.runtime import channels as ch
from services.runtime.config import param
from services.runtime.elementwise import logical_not, py_max, py_min, where
from services.runtime.limits import RATE_MAX_RAD_S, SPEED_MAX_M_S

FRAME_PERIOD_S = 1.0 / ch.FRAME_RATE_HZ
"""One decision per frame [s]: the rate limiter's step."""
DEAD_AFTER_MISSES = 3
"""Frames in a row an input may miss before the mux stops waiting for it (it waits again once it is back)."""

S = aquatrack.mux_status_t
MODES = {"pid_only": S.MODE_PID_ONLY, "shared": S.MODE_SHARED, "rl_only": S.MODE_RL_ONLY}


@dataclass(frozen=True)
class MuxConfig:
    mode: str = param("shared", "who may drive: pid_only (baseline), shared (curriculum), rl_only", choices=MODES)
    outer_margin_start: float = param(0.2, "outer-region margin at the start, fraction of the image size [-]")
    outer_margin_end: float = param(0.0, "outer-region margin at the end of the schedule [-]")
    outer_margin_decay_frames: int = param(0, "frames over which the margin shrinks linearly; 0 keeps the start [frames]")
    random_action_prob: float = param(0.3, "probability of a random action in the outer region (shared mode) [-]")
    random_levels: int = param(9, "discrete levels of the random actions over [-max, max] [count]")
    stale_s: float = param(0.2, "DEPTH older than this (message time, against the frame's) is stale [s]; the "
                                       "controllers' proposals count only for their own frame")
    tracks_timeout_s: float = param(0.1, "no TRACKS for this long (wall time): publish stops at the frame rate; 0: "
                                   "off (lockstep, where the simulator waits for each frame's command) [s]")
    max_area: float = param(0.3, "box area fraction above which the target is too close: stop [-]")
    max_depth_m: float = param(25.0, "depth above which the robot rises [m]")
    rise_heave_m_s: float = param(0.3, "heave speed while too deep [m/s]")
    search_speed_m_s: float = param(0.1, "forward speed during the spiral search [m/s]")
    yaw_rate_max_rad_s: float = param(RATE_MAX_RAD_S, "yaw-rate saturation [rad/s]")
    pitch_rate_max_rad_s: float = param(RATE_MAX_RAD_S, "pitch-rate saturation [rad/s]")
    speed_max_m_s: float = param(SPEED_MAX_M_S, "forward-speed saturation [m/s]")
    rate_accel_max_rad_s2: float = param(6.0, "largest change of yaw or pitch rate per second [rad/s^2]")
    speed_accel_max_m_s2: float = param(1.0, "largest change of forward speed per second [m/s^2]")
    seed: int = param(0, "seed of the exploration draws [-]")


def outer_margin(c: MuxConfig, frames_decided):
    """Outer-region margin after ``frames_decided`` decisions (int or array): start, shrinking linearly to
    the end over the decay frames (0: the start for ever). Shared by MuxCore and the batched research stack."""
    if c.outer_margin_decay_frames <= 0:
        return c.outer_margin_start + 0.0 * frames_decided
    frac = py_min(1.0, frames_decided / c.outer_margin_decay_frames)
    return c.outer_margin_start + frac * (c.outer_margin_end - c.outer_margin_start)


def in_outer_region(xc, yc, margin):
    """Whether the target centre lies within ``margin`` of the image border (floats or arrays)."""
    return py_max(abs(xc), abs(yc)) > 1.0 - 2.0 * margin


def rate_limited(target, previous, max_abs: float, step: float):
    """``target`` saturated to [-max_abs, max_abs], then moved at most ``step`` from ``previous``."""
    target = py_min(max_abs, py_max(-max_abs, target))
    return py_min(previous + step, py_max(previous - step, target))


def limit_command(c: MuxConfig, speed, yaw, pitch, last_speed, last_yaw, last_pitch):
    """(speed, yaw, pitch) saturated and rate-limited against the last command, one decision per frame
    (the step is accel x FRAME_PERIOD_S), speed never negative; floats or arrays."""
    dt = FRAME_PERIOD_S
    yaw = rate_limited(yaw, last_yaw, c.yaw_rate_max_rad_s, c.rate_accel_max_rad_s2 * dt)
    pitch = rate_limited(pitch, last_pitch, c.pitch_rate_max_rad_s, c.rate_accel_max_rad_s2 * dt)
    speed = py_max(0.0, rate_limited(speed, last_speed, c.speed_max_m_s, c.speed_accel_max_m_s2 * dt))
    return speed, yaw, pitch


ORDERS = {("pid_only", False): (S.SOURCE_PID,), ("rl_only", False): (S.SOURCE_DQN, S.SOURCE_PID),
          ("shared", False): (S.SOURCE_DQN, S.SOURCE_PID), ("shared", True): (S.SOURCE_PID, S.SOURCE_DQN)}
"""The controllers the policy tries, first choice first, per (mode, target in the outer region)."""


def policy_source(mode: str, lost, outer, explore, pid_fresh, dqn_fresh, spiral_fresh):
    """The source (S.SOURCE_*) the policy takes: the spiral while the target is lost; a random action where
    ``explore`` (shared mode, drawn in the outer region); else the first fresh controller of ORDERS; stop when
    none is fresh. Floats or arrays (the mux service and the batched research stack)."""
    fresh = {S.SOURCE_PID: pid_fresh, S.SOURCE_DQN: dqn_fresh}

    def first_fresh(order):
        chosen = S.SOURCE_STOP
        for source in reversed(order):
            chosen = where(fresh[source], source, chosen)
        return chosen

    driving = first_fresh(ORDERS[(mode, False)])
    if mode == "shared":
        driving = where(explore, S.SOURCE_RANDOM, where(outer, first_fresh(ORDERS[(mode, True)]), driving))
    return where(lost, where(spiral_fresh, S.SOURCE_SPIRAL, S.SOURCE_STOP), driving)


def command_speed(c: MuxConfig, lost, source, pid_speed_fresh, pid_speed):
    """The forward speed of the policy's decision: the search speed while the spiral searches, the PID's where
    a controller or a random action drives and the PID's speed is fresh, else 0. Floats or arrays."""
    driving = (source != S.SOURCE_STOP) & pid_speed_fresh
    return where(source == S.SOURCE_SPIRAL, c.search_speed_m_s, where(logical_not(lost) & driving, pid_speed, 0.0))


def safety(c: MuxConfig, lost, area, depth_fresh, depth_m, speed, pitch):
    """The safety rules on a decision: too close (the target's box area fraction over max_area) -> speed 0;
    too deep (a fresh depth over max_depth_m) -> speed 0, pitch 0 and the rise's heave. Returns (speed, pitch,
    heave, flags). Floats or arrays."""
    too_close = logical_not(lost) & (area > c.max_area)
    too_deep = depth_fresh & (depth_m > c.max_depth_m)
    speed = where(too_close | too_deep, 0.0, speed)
    flags = where(too_close, S.SAFETY_TOO_CLOSE, 0) | where(too_deep, S.SAFETY_TOO_DEEP, 0)
    return speed, where(too_deep, 0.0, pitch), where(too_deep, c.rise_heave_m_s, 0.0), flags


@dataclass
class Decision:
    source: int
    reason: str
    speed: float = 0.0
    yaw: float = 0.0
    pitch: float = 0.0
    heave: float = 0.0
    flags: int = 0


class MuxCore:
    INPUTS = (ch.DQN_RATE, ch.PID_RATE, ch.PID_SPEED, ch.SPIRAL_RATE, ch.DEPTH)

    def __init__(self, config: MuxConfig):
        if config.mode not in MODES:
            raise ValueError(f"unknown mux mode {config.mode!r}; valid: {', '.join(MODES)}")
        self.config = config
        self.latest: dict[str, object] = {}
        self.rng = np.random.default_rng(config.seed)
        self.random_levels = {
            "yaw": np.linspace(-config.yaw_rate_max_rad_s, config.yaw_rate_max_rad_s, config.random_levels),
            "pitch": np.linspace(-config.pitch_rate_max_rad_s, config.pitch_rate_max_rad_s, config.random_levels)}
        self.frames_decided = 0
        self.last_cmd = aquatrack.robot_cmd_t()
        self.misses = {name: 0 for name in self.INPUTS}

    # -- inputs ---------------------------------------------------------------------------------------
    def submit(self, channel: str, msg) -> None:
        self.latest[channel] = msg

    def fresh(self, channel: str, tracks: aquatrack.track_list_t) -> bool:
        """Made for this very frame and valid (frame-driven inputs), or recent enough (depth)."""
        msg = self.latest.get(channel)
        if msg is None or not getattr(msg, "valid", True):
            return False
        if channel == ch.DEPTH:
            return abs(tracks.utime - msg.utime) <= self.config.stale_s * 1e6
        return msg.frame_seq == tracks.frame_seq

    def expected(self, tracks: aquatrack.track_list_t) -> list[str]:
        """Inputs worth waiting for at this frame: those the policy may use and that are alive
        (missed fewer than DEAD_AFTER_MISSES frames in a row)."""
        if tracks.target_lost:
            wanted = [ch.SPIRAL_RATE]
        else:
            wanted = [ch.PID_RATE, ch.PID_SPEED] + ([] if self.config.mode == "pid_only" else [ch.DQN_RATE])
        return [name for name in wanted if self.misses[name] < DEAD_AFTER_MISSES]

    def ready(self, tracks: aquatrack.track_list_t) -> bool:
        return all(self.fresh(name, tracks) for name in self.expected(tracks))

    # -- decision -------------------------------------------------------------------------------------
    def outer_margin(self) -> float:
        return float(outer_margin(self.config, self.frames_decided))

    CHANNELS = {S.SOURCE_PID: ch.PID_RATE, S.SOURCE_DQN: ch.DQN_RATE, S.SOURCE_SPIRAL: ch.SPIRAL_RATE}

    def _policy(self, tracks: aquatrack.track_list_t, margin: float) -> Decision:
        """policy_source and command_speed on this frame's inputs, with the reason the status reports."""
        c, lost = self.config, tracks.target_lost
        outer = not lost and c.mode == "shared" and bool(in_outer_region(tracks.target_state[0], tracks.target_state[1], margin))
        explore = outer and self.rng.random() < c.random_action_prob
        source = policy_source(c.mode, lost, outer, explore, self.fresh(ch.PID_RATE, tracks),
                               self.fresh(ch.DQN_RATE, tracks), self.fresh(ch.SPIRAL_RATE, tracks))
        speed = command_speed(c, lost, source, self.fresh(ch.PID_SPEED, tracks),
                              self.latest[ch.PID_SPEED].speed_m_s if self.fresh(ch.PID_SPEED, tracks) else 0.0)
        if source == S.SOURCE_RANDOM:
            return Decision(source, "outer region: random exploration", speed,
                            yaw=float(self.rng.choice(self.random_levels["yaw"])),
                            pitch=float(self.rng.choice(self.random_levels["pitch"])))
        if lost:
            reason = "target lost: spiral search" if source == S.SOURCE_SPIRAL else "target lost, spiral not fresh"
        else:
            reason = c.mode if c.mode != "shared" else ("outer region" if outer else "inner region")
            for tried in ORDERS[(c.mode, outer)]:
                if tried == source:
                    break
                reason += f"; {self.CHANNELS[tried]} not fresh"
            else:
                reason += ": no fresh controller"
        if source == S.SOURCE_STOP:
            return Decision(source, reason, flags=S.SAFETY_STALE_CONTROLLER)
        msg = self.latest[self.CHANNELS[source]]
        return Decision(source, reason, speed, yaw=msg.yaw_rate_rad_s, pitch=msg.pitch_rate_rad_s)

    def _safety(self, d: Decision, tracks: aquatrack.track_list_t) -> Decision:
        depth_fresh = self.fresh(ch.DEPTH, tracks)
        depth_m = self.latest[ch.DEPTH].depth_m if depth_fresh else 0.0
        d.speed, d.pitch, d.heave, flags = safety(self.config, tracks.target_lost, tracks.target_state[2], depth_fresh,
                                                  depth_m, d.speed, d.pitch)
        d.flags |= flags
        if flags & S.SAFETY_TOO_CLOSE:
            d.reason += "; too close: stop"
        if flags & S.SAFETY_TOO_DEEP:
            d.reason += "; too deep: rise"
        return d

    def _limit(self, d: Decision, utime: int) -> tuple[float, float, float, float]:
        """Rate limits per decision: one decision per frame, so the step is the frame period of the
        registry's ROBOT_CMD rate, never a difference of message utimes (a forged jump in time must not
        let the rates swing their whole range at once)."""
        speed, yaw, pitch = limit_command(self.config, d.speed, d.yaw, d.pitch, self.last_cmd.speed_m_s,
                                          self.last_cmd.yaw_rate_rad_s, self.last_cmd.pitch_rate_rad_s)
        return float(speed), float(yaw), float(pitch), d.heave

    def decide(self, tracks: aquatrack.track_list_t):
        """Returns (robot_cmd_t, mux_status_t) for the frame of ``tracks``."""
        for name in self.expected(tracks) + [n for n in self.INPUTS if self.misses[n] >= DEAD_AFTER_MISSES]:
            self.misses[name] = 0 if self.fresh(name, tracks) else self.misses[name] + 1
        margin = self.outer_margin()
        decision = self._safety(self._policy(tracks, margin), tracks)
        speed, yaw, pitch, heave = self._limit(decision, tracks.utime)
        if not all(math.isfinite(v) for v in (speed, yaw, pitch, heave)):
            decision = Decision(S.SOURCE_STOP, "non-finite output", flags=decision.flags | S.SAFETY_NON_FINITE)
            speed = yaw = pitch = heave = 0.0
        self.frames_decided += 1
        return self._emit(tracks.utime, tracks.frame_seq, decision, speed, yaw, pitch, heave, margin,
                          {name: self.fresh(name, tracks) for name in self.INPUTS}, tracks_fresh=True)

    def decide_without_tracks(self, utime: int):
        """No TRACKS for longer than tracks_timeout_s (wall time): stop (rate-limited), flagged; frame_seq -1."""
        d = Decision(S.SOURCE_STOP, "tracks stale: stop", flags=S.SAFETY_STALE_TRACKS)
        speed, yaw, pitch, heave = self._limit(d, utime)
        return self._emit(utime, -1, d, speed, yaw, pitch, heave, self.outer_margin(),
                          {name: False for name in self.INPUTS}, tracks_fresh=False)

    def _emit(self, utime, frame_seq, d: Decision, speed, yaw, pitch, heave, margin, fresh, tracks_fresh):
        cmd = aquatrack.robot_cmd_t()
        cmd.utime, cmd.frame_seq, cmd.source = utime, frame_seq, d.source
        cmd.speed_m_s, cmd.yaw_rate_rad_s, cmd.pitch_rate_rad_s, cmd.heave_m_s = speed, yaw, pitch, heave
        self.last_cmd = cmd
        status = aquatrack.mux_status_t()
        status.utime, status.frame_seq, status.mode, status.source = utime, frame_seq, MODES[self.config.mode], d.source
        status.reason, status.safety_flags, status.outer_margin = d.reason, d.flags, margin
        status.dqn_fresh, status.pid_fresh, status.spiral_fresh = fresh[ch.DQN_RATE], fresh[ch.PID_RATE], fresh[ch.SPIRAL_RATE]
        status.tracks_fresh = tracks_fresh
        return cmd, status
