"""Trials that go on after a loss beyond recovery, on the batched engine or the in-process stack (the
benchmarks', the PID search's and the trainer's validation): the scenario is reset with the next restart seed
(services.launcher.lost_target.reset_seed: the bus launcher's ``--on-lost reset``), the controllers carry on,
and every frame's lost flag and out-of-view flag are kept, so that research/loss_events.py counts the loss
events at 20, 100 and 250 frames, their exposure, their causes and the time to first loss per trial."""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from research import loss_events as le
from services.launcher.lost_target import lost_beyond_recovery_now, reset_seed
from services.launcher.metrics import LOST_LIMIT_FRAMES, TrialMetrics
from sim.camera import out_of_view

AXES = ("yaw", "pitch")
DEFAULT_CHUNK = 256
"""Trials per batch of the batched engine."""


def _episode_totals(episodes: list[dict]) -> dict:
    """A trial's reward figures from its episodes' summaries (TrialMetrics.summary / BatchMetrics.summary):
    immediate reward, mean x_c and mean confidence seen = the visible frames' mean over the whole trial, cumulative
    and the x_c histogram = the sum."""
    visible = sum(int(e["visible_frames"]) for e in episodes)
    out = {"visible_frames": visible}
    for axis in AXES:
        out[f"immediate_reward_{axis}"] = (sum(e[f"immediate_reward_{axis}"] * e["visible_frames"] for e in episodes)
                                           / visible if visible else 0.0)
        out[f"cumulative_reward_{axis}"] = float(sum(e[f"cumulative_reward_{axis}"] for e in episodes))
    out["target_x_mean"] = sum(e["target_x_mean"] * e["visible_frames"] for e in episodes) / visible if visible else 0.0
    out["confidence_mean"] = (sum(e["confidence_mean"] * e["visible_frames"] for e in episodes) / visible
                              if visible else 0.0)
    out["target_x_hist"] = np.sum([e["target_x_hist"] for e in episodes], axis=0).astype(int).tolist()
    return out


def trial_record(seed: int, lost: np.ndarray, episodes: list[dict], wall_s: float, lost_limit: int,
                 out_of_view: np.ndarray | None = None) -> dict:
    """One trial's figures: loss events per threshold (loss_events.py), resets, lost runs, rewards; with the
    per-frame ``out_of_view`` flags, each threshold's events by cause (benchmark2 PLAN.md section 3)."""
    runs = le.lost_runs(lost, lost_limit)
    by_t = le.loss_events_by_threshold(lost, le.THRESHOLDS, lost_limit)
    first_reset = next((s for s, n in runs if n > lost_limit), None)
    return {"seed": int(seed), "frames": int(len(lost)), "lost_frames": int(np.sum(lost)),
            "resets": sum(1 for _, n in runs if n > lost_limit),
            "tracking_length": int(first_reset if first_reset is not None else len(lost)),
            "tracking_censored": first_reset is None,
            "loss_events": {str(t): {"events": e.events, "exposure_frames": e.exposure_frames,
                                     "time_to_first_loss": e.time_to_first_loss, "censored": e.censored}
                            for t, e in by_t.items()},
            "lost_runs": [[int(s), int(n)] for s, n in runs], **_episode_totals(episodes), "wall_s": float(wall_s),
            **({"loss_causes": {str(t): le.loss_causes(lost, out_of_view, t, lost_limit) for t in le.THRESHOLDS},
                "out_of_view_frames": int(np.sum(out_of_view))} if out_of_view is not None else {})}


def _batched_chunk(policy, history, seeds, frames, mode, pid, world, lost_limit, detector=None) -> list[dict]:
    from research.engine.control import BatchControl, ControlConfig
    from research.engine.evaluate import trial_config
    from research.engine.stack import ClosedLoop
    from research.engine.twin import BatchedWorld

    t0 = time.perf_counter()
    per_trial = isinstance(pid, (list, tuple))
    pids = list(pid) if per_trial else [pid] * len(seeds)
    worlds = list(world) if isinstance(world, (list, tuple)) else [world] * len(seeds)
    configs = [trial_config(history, s, mode, p, "random", w, detector) for s, p, w in zip(seeds, pids, worlds)]
    configs = [dataclasses.replace(c, lost_limit_frames=lost_limit) for c in configs]
    n = len(seeds)
    twin = BatchedWorld(n, seeds, [c.world for c in configs], "random")
    control = BatchControl(ControlConfig.from_stack(configs[0]), seeds, policy,
                           pid_configs=[c.pid for c in configs] if per_trial else None)
    lost, unseen = np.zeros((frames, n), bool), np.zeros((frames, n), bool)
    cam = configs[0].world.camera
    episodes: list[list[dict]] = [[] for _ in range(n)]
    loop = ClosedLoop(twin, control, on_lost="reset")
    for k in range(frames):
        obs, out = loop.step()
        lost[k] = out.target_lost
        unseen[k] = out_of_view(obs.view.box, obs.view.has_box, cam.width_px, cam.height_px)
        for episode in control.episodes:
            episodes[episode.pop("env")].append(episode)
        control.episodes.clear()
    wall = (time.perf_counter() - t0) / n
    return [trial_record(s, lost[:, i], episodes[i] + [control.metrics.summary(i)], wall, lost_limit, unseen[:, i])
            for i, s in enumerate(seeds)]


def per_seed_policies(policy, seeds: list[int], history: int):
    """(loaded policies, each seed's index into them): ``policy`` one for all seeds or a list of one per seed
    (checkpoint paths or objects with q_values), each distinct one loaded once."""
    from research.engine.evaluate import load_policy

    listed = list(policy) if isinstance(policy, (list, tuple)) else [policy] * len(seeds)
    if len(listed) != len(seeds):
        raise ValueError(f"{len(listed)} policies for {len(seeds)} seeds")
    unique = list(dict.fromkeys(listed))
    return [load_policy(u, history) for u in unique], [unique.index(p) for p in listed]


def batched_continuing_trials(policy, history: int, seeds, frames: int, mode: str = "rl_only", world=None, pid=None,
                              lost_limit: int = LOST_LIMIT_FRAMES, chunk: int = DEFAULT_CHUNK,
                              detector=None) -> list[dict]:
    """One trial per seed on the batched engine, each running all ``frames`` with the scenario reset after
    every loss beyond recovery; ``policy``: a checkpoint path or anything with q_values (None in pid_only), or
    a list of one per seed (greedy; side by side in one batch through PolicyPerEnv); ``world``: WorldParams
    (None: the defaults) or a list of one per seed (ladder levels side by side); ``pid``: the PID gains
    (None: configured; the seed is the trial's), or a list of one PidConfig per seed differing in the yaw /
    pitch gains only (a gain search's candidates, side by side in one batch); ``detector``: the detector's settings
    (None: its defaults; study 3's weak half)."""
    import torch

    from research.engine.control import PolicyPerEnv
    from research.engine.evaluate import check_supported

    seeds = [int(s) for s in seeds]
    worlds = list(world) if isinstance(world, (list, tuple)) else [world] * len(seeds)
    for w in dict.fromkeys(worlds):
        check_supported(mode, w)
    agents, index = per_seed_policies(policy, seeds, history) if mode != "pid_only" else ([None], [0] * len(seeds))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for name, given in (("PID configs", pid), ("worlds", world)):
            if isinstance(given, (list, tuple)) and len(given) != len(seeds):
                raise ValueError(f"{len(given)} {name} for {len(seeds)} seeds")
        records = []
        for i in range(0, len(seeds), chunk):
            rows = index[i:i + chunk]
            agent = agents[rows[0]] if len(agents) == 1 else PolicyPerEnv(agents, rows)
            records += _batched_chunk(agent, history, seeds[i:i + chunk], frames, mode,
                                      pid[i:i + chunk] if isinstance(pid, (list, tuple)) else pid, worlds[i:i + chunk],
                                      lost_limit, detector)
        return records
    finally:
        torch.set_num_threads(threads)


def inprocess_continuing_trials(policy, history: int, seeds, frames: int, mode: str = "rl_only", world=None, pid=None,
                                lost_limit: int = LOST_LIMIT_FRAMES, detector=None) -> list[dict]:
    """The same trials on the in-process PyBullet stack (InProcessStack), one after another; after a loss
    beyond recovery SimCore.reset with the restart seed and fresh episode metrics, as vector_train does.
    ``policy`` as for batched_continuing_trials (one, or a list of one per seed)."""
    import torch

    from research.engine.evaluate import trial_config
    from research.harness.inprocess import InProcessStack
    from services.dqn.core import DqnCore

    seeds = [int(s) for s in seeds]
    agents, index = per_seed_policies(policy, seeds, history) if mode != "pid_only" else ([None], [0] * len(seeds))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    records = []
    try:
        for seed, agent in zip(seeds, (agents[k] for k in index)):
            t0 = time.perf_counter()
            cfg = dataclasses.replace(trial_config(history, seed, mode, pid, "random", world, detector),
                                      lost_limit_frames=lost_limit)
            stack = InProcessStack(cfg, dqn_core=DqnCore(cfg.controller, cfg.dqn, cfg.reward, agent) if agent else None)
            lost, unseen, episodes, resets = np.zeros(frames, bool), np.zeros(frames, bool), [], 0
            cam = cfg.world.camera
            try:
                for k in range(frames):
                    stack.step()
                    lost[k] = stack.metrics.lost_run > 0
                    view = stack.sim.view
                    unseen[k] = out_of_view(view.box or (0.0,) * 4, view.box is not None, cam.width_px, cam.height_px)
                    if lost_beyond_recovery_now(stack.metrics):
                        episodes.append(stack.metrics.summary())
                        stack.sim.reset(reset_seed(seed, resets))
                        resets += 1
                        stack.metrics = TrialMetrics(lost_limit_frames=lost_limit)
                episodes.append(stack.metrics.summary())
            finally:
                stack.close()
            records.append(trial_record(seed, lost, episodes, time.perf_counter() - t0, lost_limit, unseen))
    finally:
        torch.set_num_threads(threads)
    return records
