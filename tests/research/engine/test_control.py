"""The batched control side (research.engine.control) against N separate scalar stacks
(research.harness.inprocess.InProcessStack's cores, wired as it wires them), frame by frame."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import aquatrack
from research.engine.control import BatchControl, BatchTracker, ControlConfig, detections_from_target
from research.harness.inprocess import InProcessStack, StackConfig
from services.detector.core import DetectorConfig, DetectorCore, weaken_confidence
from services.detector.sort import SortConfig
from services.dqn.agent import DoubleDqnAgent
from services.dqn.core import ControllerConfig, DqnCore
from services.launcher.lost_target import lost_beyond_recovery_now, reset_seed
from services.launcher.metrics import TrialMetrics
from services.mux.core import MuxConfig
from services.pid.core import PidConfig
from services.runtime import channels as ch
from services.runtime.messages import detection_list

W, H = 320, 240
FRAMES = 2000
FRAME_US = 40_000


def observation_stream(seed: int, frames: int = FRAMES):
    """One env's detections [frames][rows of x1, y1, x2, y2, conf], utime [us] and depth [m]: a target
    that wanders (also to the border and out of view), grows and shrinks, with jitter, short detection
    gaps (the tracker coasts), long losses (the spiral searches; one past the lost limit), false
    positives and overlapping duplicates; the depth crosses the mux's maximum now and then."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)
    xc = 0.9 * np.sin(2 * np.pi * t / rng.uniform(150, 400) + rng.uniform(0, 6)) + 0.2 * np.sin(t / 13.0)
    yc = 0.7 * np.sin(2 * np.pi * t / rng.uniform(200, 500) + rng.uniform(0, 6))
    area = np.clip(0.04 + 0.03 * np.sin(2 * np.pi * t / rng.uniform(300, 600)) + 0.3 * (np.sin(t / 97.0) > 0.985), 0.004, 0.5)
    visible = rng.random(frames) > 0.08
    for _ in range(4):  # long losses: the track dies, the spiral searches
        start = rng.integers(100, frames - 120)
        visible[start:start + rng.integers(30, 110)] = False
    lost_start = rng.integers(frames // 5, frames - 350)  # one past the lost limit (250 frames)
    visible[lost_start:lost_start + 300] = False
    xc[rng.integers(0, frames, 40)] += 3.0  # out of view for a frame
    dets = []
    for k in range(frames):
        rows = []
        if visible[k] and abs(xc[k]) < 1.2:
            u, v, s = (xc[k] + 1) * W / 2, (yc[k] + 1) * H / 2, area[k] * W * H
            w, h = np.sqrt(s * 1.3), np.sqrt(s / 1.3)
            box = np.array([u - w / 2, v - h / 2, u + w / 2, v + h / 2]) + rng.normal(0, 2.0, 4)
            box[[0, 2]] = np.clip(box[[0, 2]], 0, W)
            box[[1, 3]] = np.clip(box[[1, 3]], 0, H)
            if box[2] - box[0] >= 1 and box[3] - box[1] >= 1:
                rows.append([*box, float(np.clip(rng.normal(0.8, 0.1), 0.05, 1.0))])
                if rng.random() < 0.03:  # a second box on the diver: two candidates for one track
                    rows.append([*(box + rng.normal(0, 3.0, 4)), 0.5])
        for _ in range(rng.poisson(0.15)):  # false positives
            fw, fh = rng.uniform(8, 40, 2)
            x, y = rng.uniform(0, W - fw), rng.uniform(0, H - fh)
            rows.append([x, y, x + fw, y + fh, float(rng.uniform(0.25, 0.45))])
        if rng.random() < 0.01:
            rows.append([np.nan, 1.0, 2.0, 3.0, 0.9])  # a bad box the detector skips
        rng.shuffle(rows)
        dets.append(rows)
    utime = 1_000_000 + t * FRAME_US + (rng.integers(-5, 5, frames) if seed % 2 else 0)
    depth = 20.0 + 6.0 * np.sin(2 * np.pi * t / rng.uniform(500, 900))
    return dets, utime.astype(np.int64), depth


def padded(streams, k: int) -> np.ndarray:
    """Frame k of every env as (N, D, 5), NaN rows past each env's detections."""
    d = max(1, max(len(s[0][k]) for s in streams))
    out = np.full((len(streams), d, 5), np.nan)
    for i, s in enumerate(streams):
        if s[0][k]:
            out[i, :len(s[0][k])] = s[0][k]
    return out


class ReplaySim:
    """Stands in for SimCore in an InProcessStack: hands out one env's recorded frames."""

    def __init__(self, stream):
        self.dets, self.utime, self.depth = stream
        self.k = 0

    def outputs(self) -> dict:
        k = self.k
        depth = aquatrack.depth_t()
        depth.utime, depth.valid, depth.depth_m = int(self.utime[k]), True, float(self.depth[k])
        return {ch.ORACLE_DETECTIONS: detection_list(self.dets[k], int(self.utime[k]), k, W, H,
                                                     aquatrack.detection_list_t.SOURCE_ORACLE),
                ch.DEPTH: depth}

    def apply_command(self, cmd) -> None:
        pass

    def advance(self) -> None:
        self.k += 1

    def close(self) -> None:
        pass


def scalar_stacks(cfg: StackConfig, seeds, streams, agent):
    stacks = []
    for seed, stream in zip(seeds, streams):
        c = replace(cfg, pid=replace(cfg.pid, seed=seed), mux=replace(cfg.mux, seed=seed))
        dqn = DqnCore(c.controller, c.dqn, c.reward, agent) if c.mux.mode != "pid_only" else None
        stack = InProcessStack(c, dqn_core=dqn)
        stack.sim.close()
        stack.sim = ReplaySim(stream)
        stacks.append(stack)
    return stacks


FIELDS = ("lost", "target_id", "x_c", "y_c", "area", "ratio", "confidence", "pid_valid", "pid_speed", "pid_yaw",
          "pid_pitch", "spiral_yaw", "spiral_pitch", "dqn_yaw_action", "dqn_pitch_action", "dqn_yaw", "dqn_pitch",
          "reward_yaw", "reward_pitch", "source", "safety_flags", "speed", "yaw", "pitch", "heave", "outer_margin",
          "lost_now", "reset_seed")
"""One row per env and frame, each side; commands, rates and rewards in SI units."""


def batch_rows(out) -> np.ndarray:
    valid = out.pid_valid
    return np.column_stack([
        out.target_lost, out.target_id, out.target_state, valid, np.where(valid, out.pid_speed, 0),
        np.where(valid, out.pid_yaw, 0), np.where(valid, out.pid_pitch, 0), out.spiral_yaw, out.spiral_pitch,
        out.dqn_action, out.dqn_yaw, out.dqn_pitch, out.reward_yaw, out.reward_pitch, out.source, out.safety_flags,
        out.speed, out.yaw, out.pitch, out.heave, out.outer_margin, out.lost_now, out.reset_seeds]).astype(float)


def scalar_row(stack, tracks, rate, stats, cmd, status, lost_now: bool, seed: int) -> list:
    speed, pid_rate, spiral = stack._speed, stack.mux.latest[ch.PID_RATE], stack.mux.latest[ch.SPIRAL_RATE]
    valid = speed.valid
    if rate is None:  # pid_only: no DQN; the batch reports -1 actions, 0 rates and the reward's terms
        from services.dqn.reward import reward_terms
        xc, yc, _a, _r, conf = tracks.target_state
        dqn = [-1, -1, 0.0, 0.0, *reward_terms(xc, yc, conf, tracks.target_lost, stack.cfg.reward)]
    else:
        dqn = [rate.yaw_action, rate.pitch_action, rate.yaw_rate_rad_s, rate.pitch_rate_rad_s, stats.reward_yaw,
               stats.reward_pitch]
    return [tracks.target_lost, tracks.target_id, *tracks.target_state, valid, speed.speed_m_s if valid else 0,
            pid_rate.yaw_rate_rad_s if valid else 0, pid_rate.pitch_rate_rad_s if valid else 0, spiral.yaw_rate_rad_s,
            spiral.pitch_rate_rad_s, *dqn, status.source, status.safety_flags, cmd.speed_m_s, cmd.yaw_rate_rad_s,
            cmd.pitch_rate_rad_s, cmd.heave_m_s, status.outer_margin, lost_now, seed]


def assert_rows_equal(batch: np.ndarray, scalar: np.ndarray, atol: float = 1e-6) -> None:
    """(frames, N, fields) each side: equal to atol (exactly for flags, ids, actions and sources)."""
    assert batch.shape == scalar.shape
    assert np.all(np.isfinite(batch))
    bad = np.argwhere(~(np.abs(batch - scalar) <= atol))
    if len(bad):
        k, i, f = bad[0]
        raise AssertionError(f"{len(bad)} differences; first at frame {k} env {i} {FIELDS[f]}: "
                             f"batched {batch[k, i, f]!r}, scalar {scalar[k, i, f]!r}")


def run_and_compare(cfg: StackConfig, seeds, frames: int = FRAMES):
    streams = [observation_stream(s, frames) for s in seeds]
    agent = DoubleDqnAgent(cfg.controller.history * 6, (cfg.controller.n_yaw_levels, cfg.controller.n_pitch_levels),
                           cfg.dqn) if cfg.mux.mode != "pid_only" else None
    stacks = scalar_stacks(cfg, seeds, streams, agent)
    batch = BatchControl(ControlConfig.from_stack(cfg), seeds, agent)
    resets = [0] * len(seeds)
    batch_out, scalar_out, summaries = [], [], []
    for k in range(frames):
        out = batch.step(padded(streams, k), [s[1][k] for s in streams], [s[2][k] for s in streams])
        batch_out.append(batch_rows(out))
        rows = []
        for i, stack in enumerate(stacks):
            tracks = stack.perceive()
            rate = stats = None
            if stack.dqn is not None:
                rate, stats = stack.dqn.step(tracks)
            cmd, status = stack.actuate(tracks, rate)
            now, seed = lost_beyond_recovery_now(stack.metrics), -1
            if now:  # the episode ends, as research.dqn.vector_train ends it
                summaries.append((i, stack.metrics.summary()))
                seed = reset_seed(seeds[i], resets[i])
                resets[i] += 1
                stack.metrics = TrialMetrics(lost_limit_frames=stack.metrics.lost_limit_frames)
            rows.append(scalar_row(stack, tracks, rate, stats, cmd, status, now, seed))
        scalar_out.append(rows)
    batch_out, scalar_out = np.array(batch_out), np.array(scalar_out, float)
    assert_rows_equal(batch_out, scalar_out)
    keys = ("frames", "tracking_length", "visible_frames", "cumulative_reward_yaw", "cumulative_reward_pitch",
            "immediate_reward_yaw", "immediate_reward_pitch", "confidence_mean")
    assert len(batch.episodes) == len(summaries)
    for (i, summary), mine in zip(sorted(summaries, key=lambda e: e[0]), sorted(batch.episodes, key=lambda e: e["env"])):
        assert mine["env"] == i
        assert [mine[key] for key in keys] == pytest.approx([summary[key] for key in keys], abs=1e-6)
    names = {0: "stop", 1: "dqn", 2: "pid", 3: "spiral", 4: "random"}
    for i, stack in enumerate(stacks):  # the running episode's figures at the end
        summary, mine = stack.metrics.summary(), batch.metrics.summary(i)
        assert [mine[key] for key in keys] == pytest.approx([summary[key] for key in keys], abs=1e-6)
        assert {names[j]: c for j, c in enumerate(mine["sources"]) if c} == dict(stack.metrics.sources)
    col = {name: j for j, name in enumerate(FIELDS)}
    flags = np.bitwise_or.reduce(scalar_out[:, :, col["safety_flags"]].astype(int).ravel())
    return {"sources": set(np.unique(scalar_out[:, :, col["source"]]).astype(int).tolist()), "flags": int(flags),
            "lost_now": int(scalar_out[:, :, col["lost_now"]].sum()), "fallback": batch.tracker.fallback_envs,
            "lost": int(scalar_out[:, :, col["lost"]].sum()), "max_abs_diff": float(np.abs(batch_out - scalar_out).max()),
            "env_frames": int(scalar_out.shape[0] * scalar_out.shape[1])}


SEEDS = [3, 11, 12, 25, 40, 41, 77, 1000]


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Small batched forwards on a busy machine crawl with torch's thread pool (its spinning threads
    contend): one thread, as the DQN service's --threads 1."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_shared_mode_equals_scalar_stacks_frame_by_frame():
    cfg = StackConfig(controller=ControllerConfig(training=False),
                      mux=MuxConfig(mode="shared", outer_margin_decay_frames=1500))
    seen = run_and_compare(cfg, SEEDS)
    # the streams exercised what they are for
    assert seen["sources"] >= {1, 2, 3, 4} and seen["lost_now"] >= len(SEEDS)
    assert seen["flags"] & 1 and seen["flags"] & 2 and seen["fallback"] > 0


def test_pid_only_with_random_setpoints_equals_scalar_stacks():
    cfg = StackConfig(pid=PidConfig(random_setpoints=True, random_setpoint_period_s=1.5), mux=MuxConfig(mode="pid_only"))
    seen = run_and_compare(cfg, SEEDS, frames=1000)
    assert seen["sources"] >= {2, 3}


def test_rl_only_equals_scalar_stacks():
    cfg = StackConfig(controller=ControllerConfig(training=False, history=5), mux=MuxConfig(mode="rl_only"))
    seen = run_and_compare(cfg, SEEDS[:4], frames=800)
    assert seen["sources"] >= {1, 3}


@pytest.mark.parametrize("detector", [DetectorConfig(), DetectorConfig(weak_half="left_half", weak_half_confidence_factor=0.5)],
                         ids=["plain", "weak left half x 0.5"])
def test_tracker_alone_equals_detector_core_on_crowded_frames(detector):
    """Many overlapping detections per frame (the association's per-env fallback often) and every track
    the tracker reports feeding the choice: the target equals DetectorCore's (also with study 3's stated
    weakness, which the target choice, by confidence x area, feels)."""
    rng = np.random.default_rng(9)
    n, frames = 6, 300
    batch = BatchTracker(n, SortConfig(), detector)
    cores = [DetectorCore(detector, SortConfig()) for _ in range(n)]
    centres = rng.uniform(60, 260, (n, 4, 2))
    for k in range(frames):
        centres += rng.normal(0, 3, centres.shape)
        dets = np.full((n, 6, 5), np.nan)
        for i in range(n):
            m = 0
            for j in range(4):
                if rng.random() < 0.8:
                    u, v = centres[i, j]
                    w, h = rng.uniform(20, 50, 2)
                    dets[i, m] = [u - w / 2, v - h / 2, u + w / 2, v + h / 2, rng.uniform(0.3, 1.0)]
                    m += 1
        state, lost, tid = batch.step(dets)
        for i, core in enumerate(cores):
            rows = dets[i][~np.isnan(dets[i, :, 0])]
            _d, tracks = core.step_detections(detection_list(rows.tolist(), k, k, W, H, 0))
            assert bool(lost[i]) == tracks.target_lost and tid[i] == tracks.target_id, (k, i)
            np.testing.assert_allclose(state[i], tracks.target_state, rtol=0, atol=1e-6)
    assert batch.fallback_envs > 0


def test_the_weak_halfs_confidence_by_hand():
    """Boxes centred at x = 100, 160 (the centre line) and 250 of a 320-px image, confidence 0.8: left_half x 0.5
    gives 0.4 to the first only, right_half to the last only; NaN padding stays NaN; factor 1 changes nothing;
    the gate acts before the factor, so a 0.35 detection is kept at 0.175."""
    dets = np.array([[[90, 50, 110, 70, 0.8], [150, 50, 170, 70, 0.8], [240, 50, 260, 70, 0.8], [np.nan] * 5]])
    left = weaken_confidence(dets, "left_half", 0.5, 320)
    assert left[0, :3, 4].tolist() == [0.4, 0.8, 0.8] and np.isnan(left[0, 3]).all()
    assert weaken_confidence(dets, "right_half", 0.5, 320)[0, :3, 4].tolist() == [0.8, 0.8, 0.4]
    for off in (weaken_confidence(dets, "", 0.5, 320), weaken_confidence(dets, "left_half", 1.0, 320)):
        assert np.array_equal(off, dets, equal_nan=True)
    core = DetectorCore(DetectorConfig(weak_half="left_half", weak_half_confidence_factor=0.5), SortConfig())
    det_msg, _tracks = core.step_detections(detection_list([[90, 50, 110, 70, 0.35]], 1, 1, W, H, 0))
    assert [d.confidence for d in det_msg.detections] == [pytest.approx(0.175)]
    with pytest.raises(ValueError, match="in \\(0, 1\\]"):
        DetectorCore(DetectorConfig(weak_half_confidence_factor=1.5), SortConfig())


def test_detections_from_target_round_trip():
    rows = detections_from_target(np.array([0.1, -0.5]), np.array([0.2, 0.0]), np.array([0.04, 0.1]), 1.5,
                                  np.array([0.9, 0.8]), np.array([True, False]), W, H)
    assert rows.shape == (2, 1, 5) and np.isnan(rows[1]).all()
    x1, y1, x2, y2, conf = rows[0, 0]
    assert ((x1 + x2) / W - 1, (y1 + y2) / H - 1) == pytest.approx((0.1, 0.2))
    assert (x2 - x1) * (y2 - y1) / (W * H) == pytest.approx(0.04) and (x2 - x1) / (y2 - y1) == pytest.approx(1.5)
