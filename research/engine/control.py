"""The control side of the in-process stack (research.harness.inprocess), batched: N environments stepped
as numpy arrays, one frame each, from each env's detections to each env's robot command, exactly as the
cores do it for one env in lockstep.

Per frame, in the in-process stack's order:
- tracker: SORT in paper mode and DetectorCore's target choice (``BatchTracker``): any number of
  detections per env (padded with NaN rows); the Kalman step, association, births, reports and deletions as
  in services.detector.sort.Sort. The association's common cases are vectorised (no detection or no
  track; every detection and track with at most one IoU candidate; no candidate at all with no more
  detections than tracks); the rest (e.g. two detections overlapping one track) run per env through
  the service's own ``associate``;
- PID (``BatchPid``): yaw/pitch/speed PIDs through services.pid.core.pid_update, random setpoints from
  each env's own generator;
- spiral search (``BatchSpiral``): services.spiral.core.segment_at / search_rates / remembered_sign;
- DQN (``BatchDqn``): the history state (services.dqn.state.step_features), one Q forward for all envs
  that see the target, argmax per head; the reward terms (services.dqn.reward.reward_term_arrays); with
  ``controller.training`` also DqnCore's learning: the transitions it stores (the executed action from the
  mux's command, the lost-target end of chain) into the shared DoubleDqnAgent, its epsilon exploration and
  the learning phases due (research.dqn.vector_train's batched engine);
- mux (``BatchMux``): services.mux.core's policy_source, command_speed, safety and limit_command on the
  batch, exploration draws from each env's own generator; in lockstep an input is fresh exactly when it is
  valid for this frame;
- metrics (``BatchMetrics``): the TrialMetrics figures the evaluation needs, counted with
  services.launcher.metrics' lost_run_after, newly_ended and x_bin, and the lost-target rule
  (services.launcher.lost_target, called on the batch).

The equations are the services' own, written once for a float and an array (the Kalman step:
services.detector.sort.predict_block / update_block / area_rate); what stays here is the batch's bookkeeping
(slots, masks, the association's vectorised common cases).

What the scalar cores have that this has not: SORT classic mode; the mux's wait-for-inputs bookkeeping
(``misses``/``ready``, which decide when the bus mux decides, never what) and its reason strings;
``decide_without_tracks`` (wall-clock stops); DqnCore's learner statistics (LEARNER_STATS) and its
lookup of the executed command by frame number (in lockstep it is always the previous frame's);
TrialMetrics' block means, x_c histogram and mux share dict (the source counts are kept per env).

Equality with N scalar cores: tests/research/engine/test_control.py (to 1e-6; in practice bit-identical but
for the Kalman covariance's (1 - k)^2, which Python's ``**`` takes from libm's pow and numpy squares: 1 ulp
apart on ~0.1% of values, seen as <= 7e-18 in the area and 6e-17 in the speed); the training DQN's
transitions and weights against the in-process trainer's: tests/research/engine/test_train.py. Speed:
tests/benchmarks/bench_control_batched.py, tests/benchmarks/bench_trainer_batched.py.
"""
from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field

import numpy as np

from services.detector.core import DetectorConfig, weaken_confidence
from services.detector.sort import BoxModel, SortConfig, area_rate, associate, predict_block, update_block
from services.dqn.core import ControllerConfig, levels, nearest_level
from services.dqn.rate_policy import command_rates, observation
from services.dqn.reward import RewardConfig, reward_term_arrays
from services.dqn.state import FEATURES, state_scales, step_features
from services.launcher.lost_target import lost_beyond_recovery_now, reset_seed
from services.launcher.metrics import HIST_BINS, LOST_LIMIT_FRAMES, SENSITIVITY_LOST_LIMITS, lost_run_after, newly_ended, x_bin
from services.mux.core import MuxConfig, S, command_speed, in_outer_region, limit_command, outer_margin, policy_source, safety
from services.pid.core import PidConfig, PidGains, pid_update, speed_command
from services.spiral.core import SpiralConfig, longest_k, remembered_sign, search_rates, segment_at

N_SOURCES = 5
"""mux_status_t.SOURCE_* codes are 0..4 (stop, dqn, pid, spiral, random)."""


@dataclass(frozen=True)
class ControlConfig:
    """The control-side fields of research.harness.inprocess.StackConfig (``from_stack``)."""
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    sort: SortConfig = field(default_factory=SortConfig)
    pid: PidConfig = field(default_factory=PidConfig)
    spiral: SpiralConfig = field(default_factory=SpiralConfig)
    controller: ControllerConfig = field(default_factory=lambda: ControllerConfig(training=False))
    reward: RewardConfig = field(default_factory=RewardConfig)
    mux: MuxConfig = field(default_factory=MuxConfig)
    lost_limit_frames: int = LOST_LIMIT_FRAMES

    @classmethod
    def from_stack(cls, stack) -> ControlConfig:
        return cls(stack.detector, stack.sort, stack.pid, stack.spiral, stack.controller, stack.reward, stack.mux,
                   stack.lost_limit_frames)


def detections_from_target(xc, yc, area, ratio, confidence, visible, width_px: int, height_px: int) -> np.ndarray:
    """(N, 1, 5) detection rows x1, y1, x2, y2, confidence [px] of one target box per env from its centre
    (x_c, y_c in [-1, 1]), area fraction and aspect ratio w/h; NaN rows where not visible."""
    u, v = (np.asarray(xc) + 1) * width_px / 2, (np.asarray(yc) + 1) * height_px / 2
    s = np.asarray(area) * width_px * height_px
    w = np.sqrt(s * ratio)
    h = s / w
    rows = np.stack([u - w / 2, v - h / 2, u + w / 2, v + h / 2, np.asarray(confidence, float) + 0 * u], axis=-1)
    return np.where(np.asarray(visible, bool)[:, None], rows, np.nan)[:, None, :]


# -- tracker -----------------------------------------------------------------------------------------
class BatchTracker:
    """SORT in paper mode (services.detector.sort.Sort) and DetectorCore's target selection for N envs.

    Tracks live in K slots per env (K grows when a frame needs more); the scalar tracker's list order
    (birth order) is the slots' id order. Every float operation is the scalar one, in its order."""

    def __init__(self, n: int, sort: SortConfig, detector: DetectorConfig, slots: int | None = None):
        if sort.classic:
            raise ValueError("the batched tracker implements SORT's paper mode only (SortConfig.classic False)")
        self.n, self.cfg, self.det_cfg = n, sort, detector
        m = BoxModel(False)
        self.dim = m.dim_z
        self.q_pos, self.q_vel = np.array(m.q_pos), np.array(m.q_vel)
        self.p0_pos, self.p0_vel, self.r = np.array(m.p0_pos), np.array(m.p0_vel), np.array(m.r)
        self.born_hits = m.born_hits
        k = slots or 8  # grows on demand; at most max_age + 2 per detection a frame
        self.alive = np.zeros((n, k), bool)
        self.id = np.zeros((n, k), np.int64)
        self.x, self.v, self.p00, self.p01, self.p11 = (np.zeros((n, k, self.dim)) for _ in range(5))
        self.age, self.hits, self.hit_streak, self.tsu = (np.zeros((n, k), np.int64) for _ in range(4))
        self.score = np.zeros((n, k))
        self.next_id = np.ones(n, np.int64)
        self.frame_count = np.zeros(n, np.int64)
        self.target_id = np.full(n, -1, np.int64)
        self.frames_lost = np.zeros(n, np.int64)
        self.skipped_boxes = np.zeros(n, np.int64)
        self.fallback_envs = 0
        """Env frames whose association ran through the scalar ``associate`` (diagnostics)."""
        w, h = detector.width_px, detector.height_px
        self.offset = np.array([w / 2, h / 2, 0, 0, 0])
        self.scale = np.array([2.0 / w, 2.0 / h, 1.0 / (w * h), 1.0, 1.0])

    def _grow(self, extra: int) -> None:
        def pad(a):
            return np.concatenate([a, np.zeros((a.shape[0], extra) + a.shape[2:], a.dtype)], axis=1)
        for name in ("alive", "id", "x", "v", "p00", "p01", "p11", "age", "hits", "hit_streak", "tsu", "score"):
            setattr(self, name, pad(getattr(self, name)))

    def _predict(self) -> np.ndarray:
        """Every slot's predict (dead slots too: cheaper than masking; they are never read); returns the
        predicted boxes (N, K, 4) and drops the tracks whose box is NaN."""
        self.v[:, :, 2] = area_rate(self.x[:, :, 2], self.v[:, :, 2])
        self.x, self.p00, self.p01, self.p11 = predict_block(self.x, self.v, self.p00, self.p01, self.p11, self.q_pos,
                                                             self.q_vel)
        x = self.x
        self.age += 1
        self.hit_streak[self.tsu > 0] = 0
        self.tsu += 1
        s = x[:, :, 2]
        w = np.sqrt(np.where(s * x[:, :, 3] > 0, s * x[:, :, 3], np.nan))
        h = s / w
        boxes = np.stack([x[:, :, 0] - w / 2, x[:, :, 1] - h / 2, x[:, :, 0] + w / 2, x[:, :, 1] + h / 2], axis=-1)
        self.alive &= ~np.isnan(boxes[:, :, 0])
        return boxes

    def _clean(self, dets: np.ndarray) -> np.ndarray:
        ok = np.all(np.isfinite(dets), axis=2) & (dets[:, :, 2] > dets[:, :, 0]) & (dets[:, :, 3] > dets[:, :, 1])
        # NaN rows are padding, not skipped boxes
        self.skipped_boxes += (~ok & ~np.all(np.isnan(dets), axis=2)).sum(axis=1)
        return ok & (dets[:, :, 4] >= self.det_cfg.min_confidence)

    def _fallback(self, e: int, dets, ok, boxes, matches: list, births: list) -> None:
        """One env's association through the scalar ``associate`` on its lists in the scalar order."""
        slots = np.flatnonzero(self.alive[e])
        slots = slots[np.argsort(self.id[e, slots], kind="stable")]
        det_idx = np.flatnonzero(ok[e])
        pairs, new_dets, _ = associate(dets[e, det_idx].tolist(), boxes[e, slots].tolist(), self.cfg.iou_threshold)
        matches.extend((e, int(det_idx[d]), int(slots[t])) for d, t in pairs)
        births.extend((e, int(det_idx[d]), rank) for rank, d in enumerate(new_dets))
        self.fallback_envs += 1

    def _associate(self, dets, ok, boxes):
        """(matches (env, det, slot) arrays, births (env, det, rank) arrays) of this frame."""
        thr = self.cfg.iou_threshold
        a, b = dets[:, :, None, :], boxes[:, None, :, :]
        w = np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0])
        h = np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1])
        inter = w * h
        area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
        area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
        pair = ok[:, :, None] & self.alive[:, None, :]
        iou = np.where(pair & (w > 0) & (h > 0), inter / (area_a + area_b - inter), 0.0)
        cand = pair & (iou > thr)
        det_cands, trk_cands = cand.sum(axis=2), cand.sum(axis=1)
        any_cand = det_cands.any(axis=1)
        n_det, n_trk = ok.sum(axis=1), self.alive.sum(axis=1)
        trivial = (n_det == 0) | (n_trk == 0)
        unique = any_cand & (det_cands.max(axis=1, initial=0) <= 1) & (trk_cands.max(axis=1, initial=0) <= 1)
        no_cand = ~any_cand & (n_det <= n_trk) & ~(pair & (iou == thr)).any(axis=(1, 2))
        fast = trivial | unique | no_cand
        matched = unique[:, None] & (det_cands == 1)
        me, md = np.nonzero(matched)
        mk = np.argmax(cand[me, md], axis=1)
        born = ok & ~matched & fast[:, None]
        be, bd = np.nonzero(born)
        br = (np.cumsum(born, axis=1) - 1)[be, bd]
        slow = np.flatnonzero(~fast)
        if len(slow):
            extra_m: list = []
            extra_b: list = []
            for e in slow:
                self._fallback(int(e), dets, ok, boxes, extra_m, extra_b)
            if extra_m:
                em = np.array(extra_m, np.int64).reshape(-1, 3)
                me, md, mk = np.concatenate([me, em[:, 0]]), np.concatenate([md, em[:, 1]]), np.concatenate([mk, em[:, 2]])
            if extra_b:
                eb = np.array(extra_b, np.int64).reshape(-1, 3)
                be, bd, br = np.concatenate([be, eb[:, 0]]), np.concatenate([bd, eb[:, 1]]), np.concatenate([br, eb[:, 2]])
        return (me, md, mk), (be, bd, br)

    def _update(self, me, md, mk, z, conf) -> None:
        """The Kalman update (services.detector.sort.update_block) of the matched slots."""
        updated = update_block(*(a[me, mk] for a in (self.x, self.v, self.p00, self.p01, self.p11)), z[me, md], self.r)
        for arr, val in zip((self.x, self.v, self.p00, self.p01, self.p11), updated):
            arr[me, mk] = val
        self.tsu[me, mk] = 0
        self.hits[me, mk] += 1
        self.hit_streak[me, mk] += 1
        self.score[me, mk] = conf[me, md]

    def _birth(self, be, bd, br, z, conf) -> None:
        if not len(be):
            return
        counts = np.bincount(be, minlength=self.n)
        free = (~self.alive).sum(axis=1)
        if (counts > free).any():
            self._grow(int((counts - free).max()) + 4)
        order = np.argsort(self.alive, axis=1, kind="stable")  # free slots first, in slot order
        k = order[be, br]
        self.alive[be, k] = True
        self.id[be, k] = self.next_id[be] + br
        self.x[be, k] = z[be, bd]
        self.v[be, k] = 0.0
        self.p00[be, k] = self.p0_pos
        self.p01[be, k] = 0.0
        self.p11[be, k] = self.p0_vel
        self.age[be, k] = 0
        self.tsu[be, k] = 0
        self.hits[be, k] = self.hit_streak[be, k] = self.born_hits
        self.score[be, k] = conf[be, bd]
        self.next_id += counts

    def step(self, dets: np.ndarray):
        """One frame: ``dets`` (N, D, 5) rows x1, y1, x2, y2, confidence [px] (NaN rows: none). Returns
        (target_state (N, 5) as x_c, y_c, area fraction, ratio, confidence; target_lost (N,); target_id (N,))."""
        c = self.cfg
        dets = np.asarray(dets, float).reshape(self.n, -1, 5)
        self.frame_count += 1
        with np.errstate(all="ignore"):
            boxes = self._predict()
            ok = self._clean(dets)
            d = self.det_cfg
            dets = weaken_confidence(dets, d.weak_half, d.weak_half_confidence_factor, d.width_px)
            (me, md, mk), (be, bd, br) = self._associate(dets, ok, boxes)
            bw, bh = dets[:, :, 2] - dets[:, :, 0], dets[:, :, 3] - dets[:, :, 1]
            z = np.stack([dets[:, :, 0] + bw / 2, dets[:, :, 1] + bh / 2, bw * bh, bw / bh, dets[:, :, 4]], axis=-1)
            conf = dets[:, :, 4]
            self._update(me, md, mk, z, conf)
            self._birth(be, bd, br, z, conf)
        early = (self.frame_count <= c.min_hits)[:, None]
        shown = self.alive & ((self.hits >= c.min_hits) | early) & (self.tsu <= c.max_age)
        self.alive &= self.tsu <= c.max_age
        return self._target(shown)

    def _target(self, shown):
        """DetectorCore.track_list's choice: the current target while it is reported, else the reported
        track of the highest confidence x area (the oldest on a tie)."""
        rows = np.arange(self.n)
        conf, area = self.x[:, :, 4], self.x[:, :, 2] * self.scale[2]  # the normalised state's entries, exactly
        score = np.where(0.0 > conf, 0.0, conf) * np.where(0.0 > area, 0.0, area)
        masked = np.where(shown, score, -np.inf)
        best_score = masked.max(axis=1, initial=-np.inf)
        big = np.iinfo(np.int64).max
        best = np.argmin(np.where(shown & (masked == best_score[:, None]), self.id, big), axis=1)
        current = shown & (self.id == self.target_id[:, None])
        has_current = current.any(axis=1)
        chosen = np.where(has_current, np.argmax(current, axis=1), best)
        found = shown.any(axis=1)
        self.target_id = np.where(found, self.id[rows, chosen], -1)
        self.frames_lost = np.where(found, 0, self.frames_lost + 1)
        target_state = np.where(found[:, None], (self.x[rows, chosen] - self.offset) * self.scale, 0.0)
        return target_state, ~found, self.target_id.copy()


# -- PID ----------------------------------------------------------------------------------------------
class BatchPidBank:
    """N services.pid.core.Pid with the same gains (state as arrays, update through ``pid_update``)."""

    def __init__(self, n: int, gains: PidGains):
        self.gains = gains
        self.integral, self.filtered, self.last_t = np.zeros(n), np.zeros(n), np.zeros(n)
        self.has_filtered, self.has_t = np.zeros(n, bool), np.zeros(n, bool)

    def reset(self, mask) -> None:
        self.integral[mask] = 0.0
        self.has_filtered[mask] = False
        self.has_t[mask] = False

    def update(self, error, t_s, mask) -> np.ndarray:
        out, integral, filtered = pid_update(self.gains, self.integral, self.filtered, self.has_filtered, self.last_t,
                                             self.has_t, error, t_s)
        self.integral = np.where(mask, integral, self.integral)
        self.filtered = np.where(mask, filtered, self.filtered)
        self.last_t = np.where(mask, t_s, self.last_t)
        self.has_filtered |= mask
        self.has_t |= mask
        return out


RATE_GAIN_FIELDS = tuple(f"{axis}_{g}" for axis in ("yaw", "pitch") for g in ("kp", "ki", "kd"))
"""The PidConfig fields that may differ between the envs of one BatchPid (a gain search's candidates)."""


def env_rate_gains(config: PidConfig, axis: str, env_configs) -> PidGains:
    """``config``'s gains of ``axis`` with kp, ki, kd as arrays, one entry per env from ``env_configs``
    (PidConfigs that differ from ``config`` in RATE_GAIN_FIELDS and the seed at most, each env's seed being
    BatchPid's ``seeds``; ValueError otherwise)."""
    for other in env_configs:
        diff = [f.name for f in dataclasses.fields(PidConfig) if f.name not in (*RATE_GAIN_FIELDS, "seed")
                and getattr(other, f.name) != getattr(config, f.name)]
        if diff:
            raise ValueError(f"per-env PID configs may differ only in the yaw/pitch gains, not in {', '.join(diff)}")
    return dataclasses.replace(config.rate_gains(axis), **{g: np.array([getattr(c, f"{axis}_{g}") for c in env_configs])
                                                           for g in ("kp", "ki", "kd")})


class BatchPid:
    """services.pid.core.PidCore for N envs; random setpoints (if enabled) from each env's own generator.
    ``env_configs``: one PidConfig per env whose yaw / pitch gains that env runs (``env_rate_gains``)."""

    def __init__(self, n: int, config: PidConfig, seeds, env_configs=None):
        self.config = config
        rate = ({axis: env_rate_gains(config, axis, env_configs) for axis in ("yaw", "pitch")} if env_configs is not None
                else {axis: config.rate_gains(axis) for axis in ("yaw", "pitch")})
        self.yaw = BatchPidBank(n, rate["yaw"])
        self.pitch = BatchPidBank(n, rate["pitch"])
        self.speed = BatchPidBank(n, config.speed_gains())
        self.rngs = [np.random.default_rng(int(s)) for s in seeds] if config.random_setpoints else []
        self.setpoint = np.zeros((n, 2))
        self.next_setpoint_t = np.full(n, -np.inf)

    def _update_setpoints(self, visible, t_s) -> None:
        c = self.config
        for i in np.flatnonzero(visible & (t_s >= self.next_setpoint_t)):
            self.setpoint[i] = self.rngs[i].uniform(-c.random_setpoint_max, c.random_setpoint_max, size=2)
            self.next_setpoint_t[i] = t_s[i] + c.random_setpoint_period_s

    def step(self, lost, target_state, utime):
        """(speed, yaw, pitch, valid) for the frame; 0 and invalid where the target is lost (the PIDs reset)."""
        c = self.config
        t_s = utime * 1e-6
        visible = ~lost
        for bank in (self.yaw, self.pitch, self.speed):
            bank.reset(lost)
        if c.random_setpoints:
            self._update_setpoints(visible, t_s)
        xc, yc, area = target_state[:, 0], target_state[:, 1], target_state[:, 2]
        yaw = self.yaw.update(xc - self.setpoint[:, 0], t_s, visible)
        pitch = self.pitch.update(yc - self.setpoint[:, 1], t_s, visible)
        speed = speed_command(c, self.speed.update(c.area_setpoint - area, t_s, visible))
        valid = visible & np.isfinite(speed)
        return np.where(valid, speed, 0.0), np.where(visible, yaw, 0.0), np.where(visible, pitch, 0.0), valid


# -- spiral search ------------------------------------------------------------------------------------
class BatchSpiral:
    """services.spiral.core.SpiralCore for N envs."""

    def __init__(self, n: int, config: SpiralConfig):
        self.config = config
        self.k_longest = longest_k(config)
        self.last_x_sign, self.last_y_sign = np.ones(n, np.int64), np.ones(n, np.int64)
        self.first_x, self.first_y = np.ones(n, np.int64), np.ones(n, np.int64)
        self.searching = np.zeros(n, bool)
        self.seg_n, self.seg_end_us, self.seg_us = (np.zeros(n, np.int64) for _ in range(3))
        self.seg_yaw, self.seg_dir = np.zeros(n, bool), np.zeros(n, np.int64)
        self.leap_us = round(2e6 * config.max_duration_s)

    def _set_segment(self, idx) -> None:
        is_yaw, direction, duration = segment_at(self.seg_n[idx], self.first_x[idx], self.first_y[idx], self.config,
                                                 self.k_longest)
        self.seg_yaw[idx], self.seg_dir[idx] = is_yaw, direction
        self.seg_us[idx] = np.rint(duration * 1e6).astype(np.int64)

    def step(self, lost, target_state, utime):
        """(yaw, pitch, valid): the search's rates where the target is lost, 0 and invalid elsewhere."""
        visible = ~lost
        self.last_x_sign = np.where(visible, remembered_sign(self.last_x_sign, target_state[:, 0]),
                                    self.last_x_sign).astype(np.int64)
        self.last_y_sign = np.where(visible, remembered_sign(self.last_y_sign, target_state[:, 1]),
                                    self.last_y_sign).astype(np.int64)
        self.searching &= lost
        t = np.asarray(utime, np.int64)
        jumped = self.searching & ((t < self.seg_end_us - self.seg_us) | (t > self.seg_end_us + self.leap_us))
        self.searching &= ~jumped
        start = np.flatnonzero(lost & ~self.searching)
        if len(start):
            self.first_x[start], self.first_y[start] = self.last_x_sign[start], self.last_y_sign[start]
            self.seg_n[start] = 0
            self._set_segment(start)
            self.seg_end_us[start] = t[start] + self.seg_us[start]
            self.searching[start] = True
        while True:
            advance = np.flatnonzero(lost & (t >= self.seg_end_us))
            if not len(advance):
                break
            self.seg_n[advance] += 1
            self._set_segment(advance)
            self.seg_end_us[advance] += self.seg_us[advance]
        yaw, pitch = search_rates(self.seg_yaw, self.seg_dir, self.config)
        return np.where(lost, yaw, 0.0), np.where(lost, pitch, 0.0), lost.copy()


# -- DQN ------------------------------------------------------------------------------------------------
class PolicyPerEnv:
    """Greedy policies side by side in one batch: env i acts on ``policies[env_policy[i]]`` (a benchmark arm
    of K training seeds in one run). BatchDqn hands it the env of each state row (``q_values_for``)."""

    def __init__(self, policies, env_policy):
        self.policies = list(policies)
        self.env_policy = np.asarray(env_policy, np.int64)
        if self.env_policy.min(initial=0) < 0 or self.env_policy.max(initial=0) >= len(self.policies):
            raise ValueError(f"env_policy indexes {len(self.policies)} policies")

    def q_values_for(self, envs: np.ndarray, states: np.ndarray) -> list[np.ndarray]:
        """Q values per head for the states of ``envs`` (rows in that order), each row from its env's policy."""
        owner = self.env_policy[envs]
        out: list[np.ndarray] = []
        for k, policy in enumerate(self.policies):
            rows = np.flatnonzero(owner == k)
            if len(rows):
                qs = policy.q_values(states[rows])
                out = out or [np.empty((len(states), q.shape[1]), q.dtype) for q in qs]
                for o, q in zip(out, qs):
                    o[rows] = q
        return out


_BATCHES = itertools.count()


class BatchDqn:
    """services.dqn.core.DqnCore for N envs: history states, one Q forward for the envs that see the target,
    argmax per head (first maximal action, as numpy's and torch's argmax).

    With ``config.training`` (``policy`` then a DoubleDqnAgent) it learns as N DqnCores sharing the agent:
    each frame it stores, env by env, the transition DqnCore stores (s_{k-1}, the executed a_{k-1} mapped to
    the nearest levels, r_k, s_k, done False; or, where the target is lost now, the zero state and done True:
    the chain ends), acts epsilon-greedily with the agent's own schedule and draws (``act_batch``), and after
    the mux decided runs the learning the stores made due (``learn``). Greedy otherwise."""

    def __init__(self, n: int, config: ControllerConfig, reward: RewardConfig, policy):
        self.config, self.reward_cfg, self.policy = config, reward, policy
        self.chains = next(_BATCHES)
        """This batch's part of the names of its envs' chains in the agent's store (several batches, one agent:
        research.dqn.vector_train LevelBatches)."""
        if config.training and not hasattr(policy, "store"):
            raise ValueError("a training BatchDqn needs a DoubleDqnAgent (store, epsilon, act_batch, learn_if_due)")
        if isinstance(policy, PolicyPerEnv) and len(policy.env_policy) != n:
            raise ValueError(f"PolicyPerEnv for {len(policy.env_policy)} envs, not {n}")
        self.yaw_levels = levels(config.n_yaw_levels, config.yaw_rate_max_rad_s)
        self.pitch_levels = levels(config.n_pitch_levels, config.pitch_rate_max_rad_s)
        self.rate_max = np.array([config.yaw_rate_max_rad_s, config.pitch_rate_max_rad_s])
        self.scales = state_scales(config.area_scale, config.speed_scale_m_s,
                                   max(config.yaw_rate_max_rad_s, config.pitch_rate_max_rad_s))
        self.history = np.zeros((n, config.history, len(FEATURES)), np.float32)
        self.has_history = np.zeros(n, bool)
        self.prev_valid = np.zeros(n, bool)
        self.last_speed = np.zeros(n)
        self.executed = np.zeros((n, 2))

    def observe(self, lost, target_state) -> np.ndarray:
        """The history states (M, H x 6) of the M envs that see the target (in env order)."""
        visible = ~lost
        self.has_history &= visible
        prev = np.where(self.prev_valid[:, None], self.executed, 0.0)
        values = np.column_stack([target_state[:, 0], target_state[:, 1], target_state[:, 2], self.last_speed,
                                  prev[:, 0], prev[:, 1]])
        step = step_features(values, self.scales)
        go_on, fresh = visible & self.has_history, visible & ~self.has_history
        self.history[go_on, :-1] = self.history[go_on, 1:]
        self.history[go_on, -1] = step[go_on]
        self.history[fresh] = step[fresh][:, None, :]
        self.has_history |= visible
        self.prev_valid = visible
        return self.history[visible].reshape(-1, self.history.shape[1] * self.history.shape[2])

    def _store(self, chained, prev_states, lost, states, reward) -> None:
        """The transitions this frame completes, in env order (as N DqnCores store them one after another)."""
        actions = np.column_stack([nearest_level(self.yaw_levels, self.executed[chained, 0]),
                                   nearest_level(self.pitch_levels, self.executed[chained, 1])])
        row_of = np.cumsum(~lost) - 1  # env -> its row in ``states``
        zeros = np.zeros(prev_states.shape[1], np.float32)
        store = self.policy.store
        for j, i in enumerate(np.flatnonzero(chained)):
            if lost[i]:
                store(prev_states[j], actions[j], reward[i], zeros, True, env=(self.chains, i))
            else:
                store(prev_states[j], actions[j], reward[i], states[row_of[i]], False, env=(self.chains, i))

    def act(self, lost, target_state, reward):
        """(actions (N, 2), -1 where lost; yaw, pitch proposals (N,); valid (N,)). ``reward`` (N,): r_k, the
        sum of the frame's reward terms (lost penalty where lost), which training stores."""
        return self.choose(lost, self.states(lost, target_state, reward))

    def states(self, lost, target_state, reward) -> np.ndarray:
        """The frame's history states of the envs that see the target (training: the transitions they complete
        stored first); ``act``'s first half."""
        training = self.config.training
        if training:
            chained = self.prev_valid.copy()  # a chain runs into this frame: DqnCore's _prev
            prev_states = self.history[chained].reshape(int(chained.sum()), self.history[0].size)
        states = self.observe(lost, target_state)
        if training:
            self._store(chained, prev_states, lost, states, reward)
        return states

    def choose(self, lost, states, external=None):
        """``act``'s second half: the policy's actions on ``states``, or ``external`` ones: (N, 2) rate levels
        (int) or (N, 2) yaw and pitch rates [rad/s] (float, clipped to the rate limits), rows where lost ignored
        (research/engine/vector_env.py)."""
        actions = np.full((len(lost), 2), -1, np.int64)
        visible = ~lost
        if external is not None and np.asarray(external).dtype.kind == "f":
            rates = np.asarray(external, float)
            yaw = np.where(visible, np.clip(rates[:, 0], -self.config.yaw_rate_max_rad_s, self.config.yaw_rate_max_rad_s), 0.0)
            pitch = np.where(visible, np.clip(rates[:, 1], -self.config.pitch_rate_max_rad_s,
                                              self.config.pitch_rate_max_rad_s), 0.0)
            return actions, yaw, pitch, visible
        if external is not None:
            actions[visible] = np.asarray(external, np.int64)[visible]
        elif len(states):
            if self.config.training:
                actions[visible] = self.policy.act_batch(states, self.policy.epsilon())[0]
            else:
                qs = (self.policy.q_values_for(np.flatnonzero(visible), states) if isinstance(self.policy, PolicyPerEnv)
                      else self.policy.q_values(states))
                actions[visible] = np.stack([np.asarray(q).argmax(axis=1) for q in qs], axis=1)
        yaw = np.where(visible, self.yaw_levels[np.maximum(actions[:, 0], 0)], 0.0)
        pitch = np.where(visible, self.pitch_levels[np.maximum(actions[:, 1], 0)], 0.0)
        return actions, yaw, pitch, visible

    def after_command(self, pid_speed, pid_speed_valid, speed, yaw, pitch) -> None:
        """What the DQN hears after the mux decided: this frame's PID_SPEED and the executed ROBOT_CMD."""
        self.last_speed = np.where(pid_speed_valid, pid_speed, self.last_speed)
        self.executed = np.column_stack([yaw, pitch])

    def learn(self) -> int:
        """The gradient steps the frame's stores made due (DqnCore.learn: after the command is decided, so
        the next frame acts on the new weights); none in greedy evaluation."""
        return self.policy.learn_if_due() if self.config.training else 0


def pid_rates(p) -> np.ndarray:
    """The PID's yaw and pitch proposals (N, 2) [rad/s] of a frame's perception (BatchControl.perceive), zero where
    the proposal is not valid (as services.dqn.core DqnCore.on_pid takes an invalid PID_RATE)."""
    _speed, yaw, pitch, valid = p.pid
    return np.where(np.asarray(valid, bool)[:, None], np.column_stack([yaw, pitch]), 0.0)


def policy_rates(policy, p, rate_max) -> np.ndarray:
    """A rate policy's commands (N, 2) [rad/s] for a frame's perception, zero where the target is lost: ``policy``
    anything with ``actions(observations)`` in [-1, 1], ``kind`` and ``bound`` (an OnnxRatePolicy, or a learner's
    actor) in the DQN's slot of BatchControl, which passes these as external rates."""
    out = np.zeros((len(p.lost), 2))
    visible = ~p.lost
    if visible.any():
        pid = pid_rates(p)[visible]
        obs = observation(p.states, pid, policy.kind, rate_max)
        out[visible] = command_rates(policy.actions(obs), pid, policy.kind, float(policy.bound), rate_max)
    return out


# -- mux ------------------------------------------------------------------------------------------------
class BatchMux:
    """services.mux.core.MuxCore.decide for N envs in lockstep (every proposal is for this frame, so an
    input is fresh exactly when it is valid); exploration draws from each env's own generator."""

    def __init__(self, n: int, config: MuxConfig, seeds):
        self.config = config
        self.rngs = [np.random.default_rng(int(s)) for s in seeds]
        self.yaw_levels = np.linspace(-config.yaw_rate_max_rad_s, config.yaw_rate_max_rad_s, config.random_levels)
        self.pitch_levels = np.linspace(-config.pitch_rate_max_rad_s, config.pitch_rate_max_rad_s, config.random_levels)
        self.frames_decided = np.zeros(n, np.int64)
        self.last = np.zeros((n, 3))  # speed, yaw, pitch of the last command

    def _explore(self, candidates):
        """Envs (of ``candidates``, in the outer region) that explore, and their yaw and pitch."""
        c = self.config
        hit, yaw, pitch = [], [], []
        if c.random_action_prob <= 0:  # the draw could never win: skipping it changes no output
            return np.array([], np.int64), np.array([]), np.array([])
        for i in candidates:
            rng = self.rngs[i]
            if rng.random() < c.random_action_prob:
                # rng.choice(levels) draws levels[rng.integers(0, len(levels))] (numpy's Generator.choice
                # without p), at a fifth of the cost; test_control checks the sources and rates it gives
                hit.append(i)
                yaw.append(self.yaw_levels[rng.integers(0, len(self.yaw_levels))])
                pitch.append(self.pitch_levels[rng.integers(0, len(self.pitch_levels))])
        return np.array(hit, np.int64), np.array(yaw), np.array(pitch)

    def _policy(self, lost, target_state, margin, pid, spiral, dqn):
        """services.mux.core.policy_source and command_speed on the batch, the rates of the source taken."""
        c = self.config
        visible = ~lost
        outer = visible & in_outer_region(target_state[:, 0], target_state[:, 1], margin) if c.mode == "shared" \
            else np.zeros(len(lost), bool)
        hit, hit_yaw, hit_pitch = self._explore(np.flatnonzero(outer))
        explore = np.zeros(len(lost), bool)
        explore[hit] = True
        source = policy_source(c.mode, lost, outer, explore, pid[2], dqn[2], spiral[2])
        yaw, pitch = np.zeros(len(lost)), np.zeros(len(lost))
        for src, rates in ((S.SOURCE_PID, pid), (S.SOURCE_DQN, dqn), (S.SOURCE_SPIRAL, spiral)):
            taken = source == src
            yaw[taken], pitch[taken] = rates[0][taken], rates[1][taken]
        yaw[hit], pitch[hit] = hit_yaw, hit_pitch
        speed = command_speed(c, lost, source, pid[3], pid[4])
        flags = np.where(source == S.SOURCE_STOP, S.SAFETY_STALE_CONTROLLER, 0)
        return source, flags, speed, yaw, pitch

    def decide(self, lost, target_state, pid, spiral, dqn, depth_m, depth_fresh):
        """``pid``: (yaw, pitch, rate valid, speed valid, speed); ``spiral`` and ``dqn``: (yaw, pitch, valid).
        Returns (source, safety flags, speed, yaw, pitch, heave, outer margin)."""
        c = self.config
        margin = outer_margin(c, self.frames_decided)
        source, flags, speed, yaw, pitch = self._policy(lost, target_state, margin, pid, spiral, dqn)
        speed, pitch, heave, safety_flags = safety(c, lost, target_state[:, 2], depth_fresh, depth_m, speed, pitch)
        flags = flags | safety_flags
        speed, yaw, pitch = limit_command(c, speed, yaw, pitch, self.last[:, 0], self.last[:, 1], self.last[:, 2])
        bad = ~(np.isfinite(speed) & np.isfinite(yaw) & np.isfinite(pitch) & np.isfinite(heave))
        if bad.any():
            source[bad] = S.SOURCE_STOP
            flags[bad] |= S.SAFETY_NON_FINITE
            for a in (speed, yaw, pitch, heave):
                a[bad] = 0.0
        self.frames_decided += 1
        self.last = np.column_stack([speed, yaw, pitch])
        return source, flags, speed, yaw, pitch, heave, margin


# -- metrics and the lost-target rule -------------------------------------------------------------------
class BatchMetrics:
    """services.launcher.metrics.TrialMetrics's running figures for N envs (one episode each); the
    attributes ``lost_run`` and ``lost_limit_frames`` let services.launcher.lost_target judge the batch."""

    def __init__(self, n: int, lost_limit_frames: int = LOST_LIMIT_FRAMES):
        self.n, self.lost_limit_frames = n, lost_limit_frames
        self.reward = RewardConfig(lost_penalty=0.0)  # TrialMetrics' default
        self.reset(np.ones(n, bool))

    def reset(self, mask) -> None:
        if not hasattr(self, "frames"):
            n = self.n
            self.frames, self.visible_frames, self.lost_run = (np.zeros(n, np.int64) for _ in range(3))
            self.tracking_length = np.full(n, -1, np.int64)
            self.strict_lengths = np.full((n, len(SENSITIVITY_LOST_LIMITS)), -1, np.int64)
            self.cumulative, self.visible_reward = np.zeros((n, 2)), np.zeros((n, 2))
            self.confidence_sum, self.target_x_sum = np.zeros(n), np.zeros(n)
            self.target_x_hist = np.zeros((n, HIST_BINS), np.int64)
            self.sources = np.zeros((n, N_SOURCES), np.int64)
            return
        for a in (self.frames, self.visible_frames, self.lost_run, self.cumulative, self.visible_reward,
                  self.confidence_sum, self.target_x_sum, self.target_x_hist, self.sources):
            a[mask] = 0
        self.tracking_length[mask] = -1
        self.strict_lengths[mask] = -1

    def on_frame(self, lost, target_state, source) -> None:
        self.frames += 1
        ry, rp = reward_term_arrays(target_state[:, 0], target_state[:, 1], target_state[:, 4], lost, self.reward)
        self.cumulative += np.column_stack([ry, rp])
        self.lost_run = lost_run_after(lost, self.lost_run)
        newly = newly_ended(self.lost_run, self.lost_limit_frames, self.tracking_length >= 0)
        self.tracking_length[newly] = (self.frames - self.lost_run)[newly]
        for j, limit in enumerate(SENSITIVITY_LOST_LIMITS):
            newly = newly_ended(self.lost_run, limit, self.strict_lengths[:, j] >= 0)
            self.strict_lengths[newly, j] = (self.frames - self.lost_run)[newly]
        visible = ~lost
        self.visible_frames += visible
        self.visible_reward += np.where(visible[:, None], np.column_stack([ry, rp]), 0.0)
        self.confidence_sum += np.where(visible, target_state[:, 4], 0.0)
        xc = target_state[:, 0]
        self.target_x_sum += np.where(visible, xc, 0.0)
        bins = x_bin(xc)
        binned = visible & (bins >= 0)
        np.add.at(self.target_x_hist, (np.flatnonzero(binned), bins[binned]), 1)
        self.sources[np.arange(self.n), source] += 1

    def summary(self, i: int) -> dict:
        """Env i's figures as TrialMetrics.summary() names them (those kept here)."""
        n_vis = max(1, int(self.visible_frames[i]))
        tl = int(self.tracking_length[i])
        return {"frames": int(self.frames[i]), "tracking_length": tl if tl >= 0 else int(self.frames[i]),
                "lost_beyond_recovery": tl >= 0, "visible_frames": int(self.visible_frames[i]),
                "cumulative_reward_yaw": float(self.cumulative[i, 0]), "cumulative_reward_pitch": float(self.cumulative[i, 1]),
                "immediate_reward_yaw": float(self.visible_reward[i, 0] / n_vis),
                "immediate_reward_pitch": float(self.visible_reward[i, 1] / n_vis),
                "confidence_mean": float(self.confidence_sum[i] / self.visible_frames[i]) if self.visible_frames[i] else 0.0,
                "target_x_mean": float(self.target_x_sum[i] / self.visible_frames[i]) if self.visible_frames[i] else 0.0,
                "target_x_hist": self.target_x_hist[i].tolist(),
                "sources": self.sources[i].tolist()}


# -- the stack's control side -----------------------------------------------------------------------------
@dataclass
class ControlStep:
    """One frame's outputs for the N envs (commands in SI units)."""
    target_state: np.ndarray
    target_lost: np.ndarray
    target_id: np.ndarray
    pid_speed: np.ndarray
    pid_yaw: np.ndarray
    pid_pitch: np.ndarray
    pid_valid: np.ndarray
    spiral_yaw: np.ndarray
    spiral_pitch: np.ndarray
    dqn_action: np.ndarray
    dqn_yaw: np.ndarray
    dqn_pitch: np.ndarray
    reward_yaw: np.ndarray
    reward_pitch: np.ndarray
    source: np.ndarray
    safety_flags: np.ndarray
    outer_margin: np.ndarray
    speed: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    heave: np.ndarray
    lost_now: np.ndarray
    """Lost beyond recovery at this frame (the episode ended; its metrics were reset)."""
    reset_seeds: np.ndarray
    """Where lost_now: the seed to restart that env's scenario with (lost_target.reset_seed); else -1."""


@dataclass
class Perception:
    """The first half of a frame (BatchControl.perceive): what the controllers saw, before any decision."""
    target: np.ndarray
    lost: np.ndarray
    target_id: np.ndarray
    pid: tuple
    """speed, yaw, pitch, valid of the PID."""
    spiral: tuple
    """yaw, pitch, valid of the spiral search."""
    reward_yaw: np.ndarray
    reward_pitch: np.ndarray
    states: np.ndarray | None
    """The DQN's history states of the envs that see the target (env order); None without a DQN."""
    depth_m: np.ndarray
    depth_fresh: np.ndarray


class BatchControl:
    """The in-process stack's control side for N envs: per frame, detections -> tracker -> PID, spiral,
    DQN -> mux -> command, the DQN's learning (``controller.training``), then the metrics and the
    lost-target rule (as research.dqn.vector_train does: the episode's metrics restart, the controllers
    carry on).

    ``seeds``: each env's trial seed (its PID and mux generators' seeds too, as vector_train sets them);
    ``policy``: anything with ``q_values(states) -> [q per head]`` (DoubleDqnAgent, OnnxPolicy) or a
    PolicyPerEnv (greedy), a DoubleDqnAgent when training; None (no DQN) only in pid_only mode, where a
    policy's DQN still acts and, training, stores the PID's transitions (the curriculum's stage 1). ``pid_configs``: per env, the
    PidConfig whose yaw / pitch gains it runs (BatchPid's ``env_configs``; None: ``config.pid`` everywhere)."""

    def __init__(self, config: ControlConfig, seeds, policy=None, pid_configs=None):
        self.config = config
        self.seeds = np.asarray(seeds, np.int64)
        n = self.n = len(self.seeds)
        if policy is None and config.mux.mode != "pid_only":
            raise ValueError(f"mux mode {config.mux.mode!r} needs a policy")
        self.tracker = BatchTracker(n, config.sort, config.detector)
        self.pid = BatchPid(n, config.pid, self.seeds, pid_configs)
        self.spiral = BatchSpiral(n, config.spiral)
        self.dqn = BatchDqn(n, config.controller, config.reward, policy) if policy is not None else None
        self.mux = BatchMux(n, config.mux, self.seeds)
        self.metrics = BatchMetrics(n, config.lost_limit_frames)
        self.resets = np.zeros(n, np.int64)
        self.episodes: list[dict] = []
        """Summary of each finished episode (env, then BatchMetrics.summary)."""

    def step(self, dets, utime, depth_m=None, depth_fresh=None) -> ControlStep:
        """One frame of every env: ``dets`` (N, D, 5) detection rows [px] (NaN rows: none; see
        ``detections_from_target``), ``utime`` (N,) [us], ``depth_m`` (N,) the depth the mux guards
        (None: 0), ``depth_fresh`` (N,) whether that depth is fresh (None: all, as in lockstep)."""
        return self.decide(self.perceive(dets, utime, depth_m, depth_fresh))

    def perceive(self, dets, utime, depth_m=None, depth_fresh=None) -> Perception:
        """``step``'s first half: tracker, PID, spiral, the frame's reward and the DQN's states."""
        n = self.n
        utime = np.asarray(utime, np.int64)
        depth_m = np.zeros(n) if depth_m is None else np.asarray(depth_m, float)
        depth_fresh = np.ones(n, bool) if depth_fresh is None else np.asarray(depth_fresh, bool)
        target, lost, target_id = self.tracker.step(dets)
        pid = self.pid.step(lost, target, utime)
        spiral = self.spiral.step(lost, target, utime)
        reward_yaw, reward_pitch = reward_term_arrays(target[:, 0], target[:, 1], target[:, 4], lost, self.config.reward)
        states = self.dqn.states(lost, target, reward_yaw + reward_pitch) if self.dqn is not None else None
        return Perception(target, lost, target_id, pid, spiral, reward_yaw, reward_pitch, states, depth_m, depth_fresh)

    def decide(self, p: Perception, external=None) -> ControlStep:
        """``step``'s second half: the DQN's proposal (its policy's, or ``external`` actions: BatchDqn.choose),
        the mux, the DQN's learning, the metrics and the lost-target rule."""
        n = self.n
        target, lost = p.target, p.lost
        pid_speed, pid_yaw, pid_pitch, pid_valid = p.pid
        spiral_yaw, spiral_pitch, spiral_valid = p.spiral
        reward_yaw, reward_pitch = p.reward_yaw, p.reward_pitch
        if self.dqn is not None:
            if external is None and hasattr(self.dqn.policy, "actions"):  # a rate policy
                external = policy_rates(self.dqn.policy, p, self.dqn.rate_max)
            actions, dqn_yaw, dqn_pitch, dqn_valid = self.dqn.choose(lost, p.states, external)
        else:
            actions, dqn_yaw, dqn_pitch, dqn_valid = np.full((n, 2), -1), np.zeros(n), np.zeros(n), np.zeros(n, bool)
        source, flags, speed, yaw, pitch, heave, margin = self.mux.decide(
            lost, target, (pid_yaw, pid_pitch, pid_valid, pid_valid, pid_speed), (spiral_yaw, spiral_pitch, spiral_valid),
            (dqn_yaw, dqn_pitch, dqn_valid), p.depth_m, p.depth_fresh)
        if self.dqn is not None:
            self.dqn.after_command(pid_speed, pid_valid, speed, yaw, pitch)
            self.dqn.learn()
        self.metrics.on_frame(lost, target, source)
        lost_now = lost_beyond_recovery_now(self.metrics)
        seeds = np.full(n, -1, np.int64)
        if lost_now.any():
            for i in np.flatnonzero(lost_now):
                self.episodes.append({"env": int(i), **self.metrics.summary(i)})
            seeds[lost_now] = reset_seed(self.seeds, self.resets)[lost_now]
            self.resets += lost_now
            self.metrics.reset(lost_now)
        target_id = p.target_id
        return ControlStep(target, lost, target_id, pid_speed, pid_yaw, pid_pitch, pid_valid, spiral_yaw, spiral_pitch,
                           actions, dqn_yaw, dqn_pitch, reward_yaw, reward_pitch, source, flags, margin, speed, yaw,
                           pitch, heave, lost_now, seeds)
