"""Greedy evaluation trials on the batched engine: research.engine.twin.BatchedWorld (N simulated worlds)
and research.engine.control.BatchControl (the stack's control side for N envs, greedy DQN), the
in-process stack's trials (research.dqn.vector_train.greedy_trials) for many seeds at once.

``batched_trials(policy, history, seeds, frames)`` runs one trial per seed, ``chunk`` trials side by side,
each ended where the in-process path ends it (InProcessStack.run with stop_when_lost: the frame of the first
loss beyond recovery, or the frame limit), and returns per trial the summary fields TrialMetrics.summary()
gives (frames, tracking length, lost beyond recovery, tracking length under the stricter lost limits,
cumulative and immediate reward per axis, mux share, confidence mean) and the loss events per threshold
(research/loss_events.py: lost runs longer than L frames, counted on their (L+1)-th frame).
Modes: rl_only (the DQN alone, as the table's DQN columns and the validations), shared, and pid_only (no
policy: the PID columns). ``inprocess_trials`` is the same trial on the in-process PyBullet stack
(InProcessStack, one seed after another), with the same summary: the reference the batched engine equals
(tests/research/engine/test_evaluate.py; the long campaign: research/engine/parity.py).

Not covered (a caller must use the in-process or bus engine): the simple hydrodynamic model, the CNN
detector, faults, TrialMetrics' block means. Online learning with epsilon exploration is
research.dqn.vector_train's BatchedStacks, equal to the in-process trainer also with a fogged half, a weakness
table (OracleParams.calibration_file) and the confidence term (tests/research/engine/test_train.py).
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from research.engine.control import BatchControl, ControlConfig
from research.engine.stack import ClosedLoop
from research.engine.twin import BatchedWorld
from research.harness.inprocess import InProcessStack, StackConfig
from services.detector.core import DetectorConfig
from services.dqn.agent import DoubleDqnAgent, DqnConfig
from services.dqn.config import ROBOT_DQN_DEFAULTS, network_of
from services.dqn.core import ControllerConfig, DqnCore, policy_meta
from services.launcher.metrics import SENSITIVITY_LOST_LIMITS, SOURCE_NAMES
from services.mux.core import MuxConfig
from services.pid.core import PidConfig
from services.runtime.progress import progress_bar
from sim.core import WorldParams

ENGINES = ("batched", "inprocess", "bus")
"""Where evaluation trials run: the batched engine (this module), the in-process stack (one
InProcessStack per trial), the bus stack (services.launcher, every service its own process)."""
MODES = ("rl_only", "shared", "pid_only")
LOSS_THRESHOLDS = (20, 100, 250)
"""Loss-event thresholds [frames] (research.loss_events.THRESHOLDS)."""
DEFAULT_CHUNK = 256
"""Trials stepped side by side [count]."""


class EngineUnsupported(ValueError):
    """An evaluation the chosen engine cannot run (the message says why, in one line)."""


def load_policy(policy, history: int):
    """A policy for BatchControl / DqnCore: a checkpoint path (loaded as the DQN service loads it, with the
    trunk widths the checkpoint records), an exported rate policy (.onnx, services/dqn/rate_policy.py: in the
    DQN's slot through control.policy_rates) or anything with ``q_values`` or ``actions`` (as is)."""
    if policy is None or hasattr(policy, "q_values") or hasattr(policy, "actions"):
        return policy
    path = Path(policy)
    controller = ControllerConfig(history=history, training=False, stage=3)
    if path.suffix == ".onnx":
        from services.dqn.rate_policy import OnnxRatePolicy

        return OnnxRatePolicy(path, policy_meta(controller))
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, **network_of(DoubleDqnAgent.read_checkpoint(path))})
    core = DqnCore(controller, dqn, StackConfig().reward)
    core.agent.load(path, expected_meta=core.meta)
    return core.agent


def trial_config(history: int, seed: int, mode: str = "rl_only", pid: PidConfig | None = None,
                 scenario: str = "random", world: WorldParams | None = None,
                 detector: DetectorConfig | None = None) -> StackConfig:
    """The in-process stack of one evaluation trial, as research.dqn.vector_train.greedy_trials builds it
    (greedy controller, stage 3, the PID's and the mux's generators seeded with the trial's seed); ``detector``
    None: the detector's defaults."""
    controller = ControllerConfig(history=history, training=False, stage=3)
    pid = pid or PidConfig()
    base = world or WorldParams()
    world = dataclasses.replace(base, sim=dataclasses.replace(base.sim, scenario=scenario, seed=seed))
    return StackConfig(world=world, controller=controller, dqn=DqnConfig(**ROBOT_DQN_DEFAULTS),
                       mux=MuxConfig(mode=mode, seed=seed), pid=dataclasses.replace(pid, seed=seed),
                       detector=detector or DetectorConfig())


def check_supported(mode: str, world: WorldParams | None = None) -> None:
    """Raises EngineUnsupported when the batched engine cannot run this evaluation."""
    if mode not in MODES:
        raise EngineUnsupported(f"mode {mode!r}: the batched engine runs {', '.join(MODES)}")
    w = world or WorldParams()
    if w.swimmer.hydro != "coupled":
        raise EngineUnsupported(f"--engine batched runs the coupled model only, not --hydro {w.swimmer.hydro}")


def _summary(control: BatchControl, i: int, strict_row: np.ndarray, events: np.ndarray, base: dict | None = None) -> dict:
    s = base if base is not None else control.metrics.summary(i)
    counts = s.pop("sources")
    total = max(1, sum(counts))
    lost = s["lost_beyond_recovery"]
    by_limit = {str(limit): int(strict_row[j]) if strict_row[j] >= 0 else s["tracking_length"]
                for j, limit in enumerate(SENSITIVITY_LOST_LIMITS)}
    return {**s, "tracking_length_by_lost_limit": by_limit,
            "lost_by_lost_limit": {str(limit): bool(strict_row[j] >= 0 or lost)
                                   for j, limit in enumerate(SENSITIVITY_LOST_LIMITS)},
            "mux_share": {SOURCE_NAMES[k]: c / total for k, c in sorted(enumerate(counts), key=lambda kv: SOURCE_NAMES[kv[0]])
                          if c},
            "loss_events": {str(t): int(events[j]) for j, t in enumerate(LOSS_THRESHOLDS)}}


def _chunk(policy, history: int, seeds, frames: int, mode: str, pid: PidConfig | None, scenario: str,
           world: WorldParams | None, bar, recorder, start: int) -> list[dict]:
    configs = [trial_config(history, s, mode, pid, scenario, world) for s in seeds]
    n = len(seeds)
    twin = BatchedWorld(n, seeds, [c.world for c in configs], scenario)
    control = BatchControl(ControlConfig.from_stack(configs[0]), seeds, policy if mode != "pid_only" else None)
    loop = ClosedLoop(twin, control, on_lost="continue")  # a trial ends at its loss beyond recovery
    done = np.zeros(n, bool)
    results: list[dict | None] = [None] * n
    events = np.zeros((n, len(LOSS_THRESHOLDS)), np.int64)
    thresholds = np.array(LOSS_THRESHOLDS)
    for k in range(frames):
        strict = control.metrics.strict_lengths.copy()  # BatchControl resets an episode's metrics at its loss
        obs, out = loop.step()
        events += control.metrics.lost_run[:, None] == thresholds[None, :] + 1
        events[out.lost_now, -1] += 1  # the loss beyond recovery (its metrics, lost run included, were reset)
        if recorder is not None:
            recorder(start, k, obs, out, done)
        for episode in control.episodes:
            i = episode.pop("env")
            if not done[i]:
                results[i] = _summary(control, i, strict[i], events[i], episode)
                done[i] = True
                bar.update(frames - k)  # this frame and those the trial will not run
        control.episodes.clear()
        bar.update(int(n - done.sum()))
        if done.all():
            break
    strict = control.metrics.strict_lengths
    for i in np.flatnonzero(~done):
        results[i] = _summary(control, i, strict[i], events[i])
    return results


def batched_trials(policy, history: int, seeds, frames: int, mode: str = "rl_only", pid: PidConfig | None = None,
                   scenario: str = "random", world: WorldParams | None = None, chunk: int = DEFAULT_CHUNK,
                   desc: str = "batched trials", recorder=None) -> list[dict]:
    """One greedy trial per seed on the batched engine (module docstring); ``policy``: a checkpoint path or
    anything with ``q_values`` (None in pid_only); ``pid``: the PID gains (the seed is the trial's);
    ``world``: the WorldParams besides scenario and seed (coupled model); ``recorder(start, k, obs, out, done)``:
    called every frame k of the chunk of trials start, start + 1, ... (research/engine/parity.py). Summaries in
    the order of ``seeds``."""
    import torch

    check_supported(mode, world)
    if mode != "pid_only" and policy is None:
        raise EngineUnsupported(f"mode {mode} needs a policy")
    seeds = [int(s) for s in seeds]
    policy = load_policy(policy, history) if mode != "pid_only" else None
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    summaries: list[dict] = []
    t0 = time.perf_counter()
    try:
        with progress_bar(len(seeds) * frames, desc, "frame") as bar:
            for start in range(0, len(seeds), chunk):
                summaries += _chunk(policy, history, seeds[start:start + chunk], frames, mode, pid, scenario, world, bar,
                                    recorder, start)
    finally:
        torch.set_num_threads(threads)
    wall = time.perf_counter() - t0
    for s in summaries:
        s["engine"] = "batched"
        s["wall_s"] = wall / max(1, len(summaries))  # the batch's time, shared out
    return summaries


def inprocess_trials(policy, history: int, seeds, frames: int, mode: str = "rl_only", pid: PidConfig | None = None,
                     scenario: str = "random", world: WorldParams | None = None, desc: str = "in-process trials",
                     recorder=None) -> list[dict]:
    """The same trials on the in-process PyBullet stack (InProcessStack, one after another), the same summary
    (TrialMetrics.summary() and the loss events); in rl_only with a policy file this is
    research.dqn.vector_train.greedy_trials. ``recorder(t, k, state, tracks, cmd, status)``: called every frame
    (``state``: the swimmer's state of frame k, before the step; the others: the frame's messages)."""
    import torch

    seeds = [int(s) for s in seeds]
    agent = load_policy(policy, history) if mode != "pid_only" else None
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    summaries = []
    try:
        with progress_bar(len(seeds) * frames, desc, "frame") as bar:
            for t, seed in enumerate(seeds):
                summaries.append(_inprocess_trial(agent, history, seed, frames, mode, pid, scenario, world, bar,
                                                  None if recorder is None else (lambda *a, t=t: recorder(t, *a))))
    finally:
        torch.set_num_threads(threads)
    return summaries


def _inprocess_trial(agent, history, seed, frames, mode, pid, scenario, world, bar, recorder) -> dict:
    cfg = trial_config(history, seed, mode, pid, scenario, world)
    dqn = DqnCore(cfg.controller, cfg.dqn, cfg.reward, agent) if agent is not None else None
    stack = InProcessStack(cfg, dqn_core=dqn)
    events = np.zeros(len(LOSS_THRESHOLDS), np.int64)
    t0 = time.perf_counter()
    try:
        for k in range(frames):
            state = stack.sim.swimmer.state() if recorder is not None else None  # frame k's, before the step
            tracks, cmd, status = stack.step()
            events += np.array([stack.metrics.lost_run == t + 1 for t in LOSS_THRESHOLDS])
            if recorder is not None:
                recorder(k, state, tracks, cmd, status)
            bar.update()
            if stack.metrics.tracking_length is not None:
                bar.update(frames - k - 1)
                break
        summary = stack.metrics.summary()
    finally:
        stack.close()
    summary.pop("stale_tracks_stops", None)  # the bus's: none in process
    summary["loss_events"] = {str(t): int(events[j]) for j, t in enumerate(LOSS_THRESHOLDS)}
    summary["engine"] = "inprocess"
    summary["wall_s"] = time.perf_counter() - t0
    return summary


def trials(engine: str, policy, history: int, seeds, frames: int, **kwargs) -> list[dict]:
    """``batched_trials`` or ``inprocess_trials`` by name (the bus engine runs through the launcher: callers)."""
    if engine == "batched":
        return batched_trials(policy, history, seeds, frames, **kwargs)
    if engine == "inprocess":
        return inprocess_trials(policy, history, seeds, frames, **kwargs)
    raise EngineUnsupported(f"engine {engine!r}: research.engine.evaluate runs batched and inprocess")
