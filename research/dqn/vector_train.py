"""The paper's three-stage curriculum, fast: N stacks of the same cores in one process, acting in one
batch, one learner.

    .venv/bin/python -m research.dqn.vector_train --out runs/vec-h20-s0 --history 20 --seed 0

What it runs and writes, in detail: research/README.md (vector_train).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from research.engine import plateau
from research.engine.control import BatchControl, ControlConfig
from research.engine.evaluate import EngineUnsupported
from research.engine.levels import level_world, unknown_levels
from research.engine.stack import ClosedLoop
from research.engine.twin import BatchedWorld
from research.gains import TEACHERS, teacher_pid
from research.harness.inprocess import InProcessStack, StackConfig
from services.detector.core import DetectorConfig
from services.dqn.agent import DoubleDqnAgent, DqnConfig
from services.dqn.config import ROBOT_DQN_DEFAULTS, network_of
from services.dqn.core import ControllerConfig, DqnCore, policy_meta
from services.dqn.reward import RewardConfig
from services.dqn.tensorboard import LearningLog, TensorBoardMissing
from services.launcher.lost_target import lost_beyond_recovery_now, reset_seed
from services.launcher.metrics import TrialMetrics
from services.mux.core import MuxConfig
from services.pid.core import PidConfig
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import HelpFormatter, add_config_args, config_from_args, config_to_json, param, replace
from services.runtime.modelfile import write_checksum
from services.runtime.progress import progress_bar
from sim.core import WorldParams
from sim.diver import DEFAULT_SCENARIO

STAGE1_REPLAY_SIZE = 200_000
"""Replay capacity while collecting the stage-1 data set [transitions] (research.dqn.pretrain's)."""
STAGE1_NO_LEARNING = 10**12
"""learning_starts while collecting the stage-1 data set: keep every transition, learn later [transitions]."""
TRAIN_SEED_BASE = 100_000
"""Training scenario seeds: TRAIN_SEED_BASE (seed + 1) + 100 stage + stack."""


class Condition(NamedTuple):
    """A study's condition of the learning stages: the world besides scenario and seed, the reward, and the
    detector's settings (study 3's stated weakness of one half, DetectorConfig.weak_half)."""
    world: WorldParams
    reward: RewardConfig
    detector: DetectorConfig = DetectorConfig()

TRAIN_ENGINES = ("batched", "inprocess")
"""Where the trainer's stacks run (TrainerConfig.train_engine): ``BatchedStacks`` or ``VectorStacks``."""


@dataclass(frozen=True)
class TrainerConfig:
    history: int = param(ControllerConfig.history, "stacked steps H of the DQN state [steps]")
    seed: int = param(0, "training seed: network init, exploration, replay sampling and the scenario seeds [-]")
    envs: int = param(8, "stacks stepped side by side [count]")
    batch_size: int = param(50, "learner minibatch [transitions] (the paper's 50)")
    train_every: int = param(1, "env frames (stored transitions) between learning phases [frames]; 1 with "
                                "batch 50 is the single stack's schedule: fewer, larger steps learned worse per "
                                "frame of experience (results/vector_train/README.md)")
    gradient_steps: int = param(1, "gradient steps per learning phase [-]")
    learning_rate: float = param(1e-4, "Adam step size of every stage, as the bus curriculum's default [-]")
    gamma: float = param(ROBOT_DQN_DEFAULTS["gamma"], "discount [-] (the robot default)")
    hidden_sizes: tuple[int, ...] = param(DqnConfig.hidden_sizes, "widths of the shared trunk [-] (the service's "
                                          "default; another width needs --hidden-sizes where the policy is loaded)")
    stage1_frames: int = param(20_000, "PID with random setpoints, all stacks together [frames]")
    pretrain_steps: int = param(20_000, "offline gradient steps on the stage-1 data set [steps]")
    stage2_frames: int = param(60_000, "shared control, outer margin 20% -> 0, all stacks together [frames]")
    stage3_frames: int = param(120_000, "the DQN alone, learning online, all stacks together [frames]; with "
                                         "--stage3-block-frames the most it runs")
    stage3_block_frames: int = param(0, "train stage 3 to plateau (research.engine.plateau): a checkpoint every this "
                                        "many frames, each scored on the validation set, stopping after --patience "
                                        "checkpoints without improvement; stage3.pt is the best one [frames]; 0: "
                                        "one block, no validation")
    patience: int = param(2, "checkpoints without improvement on the best that end stage 3 [count] (PLAN.md section 8)")
    validation: str = param("benchmark", "validation set and objective of training to plateau: the first benchmark's "
                                         "or the second's (research.engine.plateau VALIDATION_DESIGNS)",
                            choices=tuple(plateau.VALIDATION_DESIGNS))
    budget_frames: int = param(0, "the run's budget, every stage's frames and the validation's together [frames]: "
                                  "stage 3 runs no block whose training and validation would pass it; 0: no budget")
    levels: tuple[str, ...] = param(("L0",), "difficulty levels of the training stacks in turn, stack i at level "
                                              "i mod len (research/engine/levels.py); on the batched engine each "
                                              "level's stacks step as one batch")
    plateau_validation_frames: int = param(plateau.VALIDATION_FRAMES, "frames of each validation trial of training to "
                                                                  "plateau [frames]")
    replay_size: int = param(DqnConfig.replay_size, "replay capacity of stages 2 and 3 [transitions]")
    n_step: int = param(DqnConfig.n_step, "n of the n-step returns every stage stores (services/dqn/config.py) [steps]")
    dueling: bool = param(DqnConfig.dueling, "dueling heads with one shared state value (services/dqn/config.py); the "
                                             "policy then needs --dueling true where it is loaded")
    teacher: str = param("pre-search", "the PID of stages 1 and 2 (research/gains.py TEACHERS): the pre-search gains or "
                                       "the installed tuned ones", choices=TEACHERS)
    polyak_window_updates: int = param(0, "stage 3's checkpoints act with a Polyak average of the learning net, "
                                          "theta_A <- theta_A + (theta_C - theta_A) / this after every gradient step "
                                          "(from the stage-2 weights), in place of the net itself [steps]; 0: the net")
    scenario: str = param(DEFAULT_SCENARIO, "diver scenario of the training stacks")
    train_engine: str = param("batched", "where the N stacks run: batched (BatchedStacks: research/engine's "
                                         "BatchedWorld and BatchControl, the same transitions and updates to float32 "
                                         "rounding, tests/research/engine/test_train.py) or inprocess (VectorStacks: "
                                         "N in-process PyBullet stacks of the service cores)", choices=TRAIN_ENGINES)


def stack_config(controller: ControllerConfig, dqn: DqnConfig, mux: MuxConfig, pid: PidConfig,
                 scenario: str, seed: int, condition: Condition | None = None) -> StackConfig:
    world, reward, detector = Condition(*condition) if condition else Condition(WorldParams(), RewardConfig())
    return StackConfig(world=dataclasses.replace(world, sim=replace(world.sim, scenario=scenario, seed=seed)),
                       controller=controller, dqn=dqn, reward=reward, mux=replace(mux, seed=seed),
                       pid=replace(pid, seed=seed), detector=detector)


class VectorStacks:
    """N in-process stacks whose DqnCores share ``agent``: batched acting, one learner."""

    def __init__(self, configs: list[StackConfig], agent: DoubleDqnAgent, learn: bool = True,
                 log: LearningLog | None = None):
        self.agent, self.learn, self.log = agent, learn, log
        self.stacks = [InProcessStack(cfg, DqnCore(cfg.controller, cfg.dqn, cfg.reward, agent, env=i))
                       for i, cfg in enumerate(configs)]
        self.seeds = [cfg.world.sim.seed for cfg in configs]
        self.resets = [0] * len(configs)
        self.episodes: list[dict] = []
        """One summary per finished episode: stack, first frame, then TrialMetrics.summary() fields."""
        self._episode = [TrialMetrics(lost_limit_frames=cfg.lost_limit_frames) for cfg in configs]
        self._episode_start = [0] * len(configs)
        self.n = len(configs)
        self.frames = 0
        """Env frames so far, all stacks together."""
        self.steps = 0
        """Vector steps so far (frames of each stack)."""

    def step(self) -> None:
        tracks = [stack.perceive() for stack in self.stacks]
        states = [stack.dqn.observe(t) for stack, t in zip(self.stacks, tracks)]
        acting = [i for i, s in enumerate(states) if s is not None]
        chosen: dict[int, tuple] = {}
        if acting:
            epsilon = self.stacks[0].dqn.exploration()
            actions, qs = self.agent.act_batch(np.stack([states[i] for i in acting]), epsilon)
            chosen = {i: (actions[row], [q[row] for q in qs]) for row, i in enumerate(acting)}
        for i, (stack, t) in enumerate(zip(self.stacks, tracks)):
            rate, stats = stack.dqn.respond(t, *chosen.get(i, (None, None)))
            if self.log is not None:
                self.log.on_frame(self.frames + i + 1, stats, rate)
            _cmd, status = stack.actuate(t, rate)
            self._count(i, t, status)
        self.frames += len(self.stacks)
        self.steps += 1
        if self.learn:
            self.agent.learn_if_due()

    def _count(self, i: int, tracks, status) -> None:
        episode = self._episode[i]
        episode.on_tracks(tracks)
        episode.on_mux(status)
        if lost_beyond_recovery_now(episode):
            stack = self.stacks[i]
            self.episodes.append({"stack": i, "first_frame": self._episode_start[i], **episode.summary()})
            if self.log is not None:
                self.log.on_episode(self.frames, self.episodes[-1])
            stack.sim.reset(reset_seed(self.seeds[i], self.resets[i]))
            self.resets[i] += 1
            self._episode[i] = TrialMetrics(lost_limit_frames=episode.lost_limit_frames)
            self._episode_start[i] = self.steps + 1

    def close(self) -> None:
        for stack in self.stacks:
            stack.close()
        if self.log is not None:
            self.log.close()


class BatchedStacks:
    """VectorStacks on the batched engine: the N stacks' worlds in one BatchedWorld, their control side in one
    BatchControl whose training DQN stores into, explores with and learns through ``agent`` as the N
    DqnCores do (research/engine/control.py BatchDqn); a target lost beyond recovery restarts that env's
    scenario with the same seed as VectorStacks. The stacks' configs must differ only in their seeds."""

    def __init__(self, configs: list[StackConfig], agent: DoubleDqnAgent):
        self.agent, self.n = agent, len(configs)
        seeds = [cfg.world.sim.seed for cfg in configs]
        self.world = BatchedWorld(self.n, seeds, [cfg.world for cfg in configs], configs[0].world.sim.scenario)
        self.control = BatchControl(ControlConfig.from_stack(configs[0]), seeds, agent)
        self.loop = ClosedLoop(self.world, self.control, on_lost="reset")
        self.episodes: list[dict] = []
        """One summary per finished episode: stack, first frame, then BatchMetrics.summary() fields."""
        self._episode_start = np.zeros(self.n, np.int64)
        self.frames = 0
        """Env frames so far, all stacks together."""
        self.steps = 0
        """Vector steps so far (frames of each stack)."""
        self.last_lost = np.zeros(self.n, bool)
        """Per env: the target lost in the last step's frame (loss events of a run, research/studies/study2.py)."""

    def step(self) -> None:
        control = self.control
        _obs, out = self.loop.step()
        self.last_lost = out.target_lost.copy()
        for episode in control.episodes:
            i = episode.pop("env")
            self.episodes.append({"stack": i, "first_frame": int(self._episode_start[i]), **episode})
            self._episode_start[i] = self.steps + 1
        control.episodes.clear()
        self.frames += self.n
        self.steps += 1

    def close(self) -> None:
        """Nothing to release (VectorStacks' interface)."""


class LevelBatches:
    """BatchedStacks for stacks at several levels: one batch per level (a batch shares its diver, camera and
    oracle), all learning through one agent, stepped one after the other each frame. The stacks keep their
    indices (episodes' ``stack``); acting and learning interleave by batch, so the transitions are those of
    VectorStacks up to the order in which the batches store and learn."""

    def __init__(self, configs: list[StackConfig], agent: DoubleDqnAgent):
        self.agent, self.n = agent, len(configs)
        groups: list[list[int]] = []
        for i, cfg in enumerate(configs):
            group = next((g for g in groups if same_world(configs[g[0]], cfg)), None)
            if group is None:
                groups.append([i])
            else:
                group.append(i)
        self.groups = groups
        self.batches = [BatchedStacks([configs[i] for i in g], agent) for g in groups]
        self.episodes: list[dict] = []
        self.frames = 0
        self.steps = 0
        self.last_lost = np.zeros(self.n, bool)

    def step(self) -> None:
        for rows, batch in zip(self.groups, self.batches):
            batch.step()
            self.last_lost[rows] = batch.last_lost
            self.episodes += [{**e, "stack": rows[e["stack"]]} for e in batch.episodes]
            batch.episodes.clear()
        self.frames += self.n
        self.steps += 1

    def close(self) -> None:
        """Nothing to release (VectorStacks' interface)."""


def same_world(a: StackConfig, b: StackConfig) -> bool:
    """Whether two stacks' worlds are equal but for the scenario seed (they can share one batch)."""
    return dataclasses.replace(a.world, sim=replace(a.world.sim, seed=0)) == \
        dataclasses.replace(b.world, sim=replace(b.world.sim, seed=0))


def stacks_for(engine: str, configs: list[StackConfig], agent: DoubleDqnAgent, learn: bool = True,
               log: LearningLog | None = None):
    """The trainer's N stacks on ``engine``. The batched engine learns whenever the schedule makes a phase
    due (``learn`` False needs a schedule that never does, as stage 1's), writes no TensorBoard log
    (``train`` refuses one) and steps stacks at several levels as LevelBatches."""
    if engine == "inprocess":
        return VectorStacks(configs, agent, learn, log)
    if not learn and agent.config.learning_starts < STAGE1_NO_LEARNING:
        raise ValueError("the batched engine learns on the agent's schedule: set learning_starts out of reach")
    if all(same_world(configs[0], cfg) for cfg in configs):
        return BatchedStacks(configs, agent)
    return LevelBatches(configs, agent)


def agent_for(controller: ControllerConfig, dqn: DqnConfig, checkpoint: Path | None) -> DoubleDqnAgent:
    """A fresh agent, loading ``checkpoint`` as the DQN service's --checkpoint does."""
    core = DqnCore(controller, dqn, StackConfig().reward)
    if checkpoint is not None:
        core.agent.load(checkpoint, expected_meta=core.meta)
    return core.agent


def run_stage(name: str, vec: VectorStacks | BatchedStacks | LevelBatches, frames: int) -> dict:
    """Steps ``vec`` until it has run ``frames`` env frames in all; frames_per_s counts this call's."""
    t0, frames0 = time.perf_counter(), vec.frames
    with progress_bar(frames - frames0, name, "frame") as bar:
        while vec.frames < frames:
            vec.step()
            bar.update(vec.n)
    wall = time.perf_counter() - t0
    lengths = [e["tracking_length"] for e in vec.episodes]
    return {"frames": vec.frames, "wall_s": round(wall, 1), "frames_per_s": round((vec.frames - frames0) / wall, 1),
            "updates": vec.agent.updates, "episodes": len(vec.episodes),
            "mean_episode_tracking_length": float(np.mean(lengths)) if lengths else None,
            "unfinished_episodes": vec.n}


def stage_configs(cfg: TrainerConfig, stage: int, controller: ControllerConfig, dqn: DqnConfig, mux: MuxConfig,
                  pid: PidConfig | None = None, condition: Condition | None = None) -> list[StackConfig]:
    """The envs of a stage; ``pid`` None: the curriculum's teacher (research/gains.py, ``cfg.teacher``);
    ``condition`` None: the default world and reward."""
    pid = pid or teacher_pid(cfg.teacher)
    world, reward, detector = Condition(*condition) if condition else Condition(WorldParams(), RewardConfig())
    return [stack_config(controller, dqn, mux, pid, cfg.scenario, TRAIN_SEED_BASE * (cfg.seed + 1) + 100 * stage + i,
                         Condition(level_world(cfg.levels[i % len(cfg.levels)], world), reward, detector))
            for i in range(cfg.envs)]


def train(cfg: TrainerConfig, out: Path, tensorboard: bool = False, last_stage: int = 3,
          condition: Condition | None = None) -> dict:
    """Runs the stages not yet done under ``out``, up to ``last_stage`` (1: stage 1 and pre-training only, 2:
    stop after shared control); returns the report (also written to out/train.json). ``tensorboard``: event
    files of stages 2 and 3 under out/tensorboard/. ``condition``: the world and reward of stages 2 and 3 (a
    study's arm; stage 1, the teacher's data, stays out of it, so that arms can share it: the default world at
    ``cfg.levels``, as every stage)."""
    check_budget(cfg)
    if cfg.polyak_window_updates and not cfg.stage3_block_frames:
        raise BudgetError("--polyak-window-updates averages stage 3's checkpoints: it needs --stage3-block-frames")
    if tensorboard and cfg.train_engine != "inprocess":
        raise EngineUnsupported("--tensorboard needs --train-engine inprocess: the batched engine keeps no per-frame "
                                "learner statistics")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_rate": cfg.learning_rate, "batch_size": cfg.batch_size,
                       "train_every": cfg.train_every, "gradient_steps": cfg.gradient_steps, "seed": cfg.seed,
                       "gamma": cfg.gamma, "hidden_sizes": cfg.hidden_sizes,
                       "replay_size": cfg.replay_size, "n_step": cfg.n_step, "dueling": cfg.dueling})
    report_path = out / "train.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else {}
    report["config"] = dataclasses.asdict(cfg)
    report["dqn"] = json.loads(config_to_json(dqn))
    if condition is not None:
        condition = Condition(*condition)
        report["condition"] = {"world": dataclasses.asdict(condition.world), "reward": dataclasses.asdict(condition.reward),
                               **({"detector": dataclasses.asdict(condition.detector)}
                                  if condition.detector != DetectorConfig() else {})}
    pre, stage2, stage3 = out / "pretrained.pt", out / "stage2.pt", out / "stage3.pt"
    episodes: list[dict] = []
    if not pre.is_file():
        controller = ControllerConfig(history=cfg.history, training=True, stage=1)
        collect = replace(dqn, replay_size=STAGE1_REPLAY_SIZE, learning_starts=STAGE1_NO_LEARNING)  # keep all, learn later
        agent = agent_for(controller, collect, None)
        vec = stacks_for(cfg.train_engine, stage_configs(cfg, 1, controller, collect, MuxConfig(mode="pid_only"),
                                                   teacher_pid(cfg.teacher, random_setpoints=True)), agent, learn=False)
        report["stage1"] = run_stage("stage1", vec, cfg.stage1_frames)
        episodes += [{"stage": 1, **e} for e in vec.episodes]
        vec.close()
        t0 = time.perf_counter()
        with progress_bar(cfg.pretrain_steps, "pretrain", "step") as bar:
            for _ in range(cfg.pretrain_steps):
                agent.learn_step()
                bar.update()
        report["pretrain"] = {"steps": cfg.pretrain_steps, "transitions": agent.memory.size,
                              "loss": agent.last_loss, "wall_s": round(time.perf_counter() - t0, 1)}
        agent.save(pre, meta=DqnCore(controller, dqn, StackConfig().reward, agent).meta)
        report_path.write_text(json.dumps(report, indent=2))  # each stage's record survives an interruption
    for stage, checkpoint, previous, mux, frames in (
            (2, stage2, pre, MuxConfig(mode="shared", outer_margin_decay_frames=cfg.stage2_frames // cfg.envs),
             cfg.stage2_frames),
            (3, stage3, stage2, MuxConfig(mode="rl_only"), cfg.stage3_frames)):
        if checkpoint.is_file() or stage > last_stage:
            continue
        controller = ControllerConfig(history=cfg.history, training=True, stage=stage)
        agent = agent_for(controller, dqn, previous)
        vec = stacks_for(cfg.train_engine, stage_configs(cfg, stage, controller, dqn, mux, condition=condition), agent,
                         log=LearningLog(out / "tensorboard" / f"stage{stage}") if tensorboard else None)
        if stage == 3 and cfg.stage3_block_frames > 0:
            spent = sum(report.get(f"stage{k}", {}).get("frames", 0) for k in (1, 2))
            report["stage3"] = train_to_plateau(cfg, vec, controller, out, spent)
        else:
            report[f"stage{stage}"] = run_stage(f"stage{stage}", vec, frames)
            agent.save(checkpoint, meta=policy_meta(controller))
        episodes += [{"stage": stage, **e} for e in vec.episodes]
        vec.close()
        report_path.write_text(json.dumps(report, indent=2))
    if episodes:
        with open(out / "episodes.csv", "a", newline="") as f:
            writer = csv.writer(f)
            if f.tell() == 0:
                writer.writerow(["stage", "stack", "first_frame", "tracking_length_frames",
                                 "immediate_reward_yaw", "immediate_reward_pitch"])
            writer.writerows((e["stage"], e["stack"], e["first_frame"], e["tracking_length"],
                              round(e["immediate_reward_yaw"], 4), round(e["immediate_reward_pitch"], 4))
                             for e in episodes)
    report_path.write_text(json.dumps(report, indent=2))
    return report


class BudgetError(ValueError):
    """A budget that leaves stage 3 no block; the message is the one line to print."""


def check_budget(cfg: TrainerConfig, spent_frames: int | None = None, blocks: int = 0) -> None:
    """BudgetError unless the run (``spent_frames`` before stage 3: None, stages 1 and 2 as configured) affords
    stage 3's next block with its validation (``blocks`` already run)."""
    if not cfg.budget_frames or not cfg.stage3_block_frames:
        return
    spent = cfg.stage1_frames + cfg.stage2_frames if spent_frames is None else spent_frames
    per_block = cfg.stage3_block_frames + validation_frames(cfg)
    if spent + (blocks + 1) * per_block > cfg.budget_frames:
        raise BudgetError(f"a budget of {cfg.budget_frames:,} frames leaves no stage-3 block of {per_block:,} "
                          "(training and validation)")


def validation_frames(cfg: TrainerConfig) -> int:
    """Frames of one checkpoint's validation (the design's trials of plateau_validation_frames each)."""
    sets, _rank = plateau.VALIDATION_DESIGNS[cfg.validation]
    return cfg.plateau_validation_frames * sum(len(seeds) for _level, seeds in sets)


def train_to_plateau(cfg: TrainerConfig, vec: VectorStacks | BatchedStacks | LevelBatches,
                     controller: ControllerConfig, out: Path, spent_frames: int = 0) -> dict:
    """Stage 3 in blocks of ``stage3_block_frames``: after each block the agent is saved as stage3-<frames>.pt
    and scored on the validation set (research.engine.plateau, ``cfg.validation``); it stops at the patience rule,
    at ``stage3_frames``, or before a block that would take the run (``spent_frames`` before stage 3) past
    ``budget_frames``, and stage3.pt becomes the best checkpoint. Returns the stage's report with every block
    (the validation curve) and the frames simulated, validation included (the budget B counts both)."""
    rule, blocks, t0 = plateau.Plateau(cfg.patience), [], time.perf_counter()
    average = PolyakAverage(vec.agent, cfg.polyak_window_updates) if cfg.polyak_window_updates > 0 else None

    def affordable() -> bool:
        try:
            check_budget(cfg, spent_frames, len(blocks))
        except BudgetError:
            return False
        return True

    check_budget(cfg, spent_frames)
    while not blocks or (vec.frames < cfg.stage3_frames and not rule.stalled and affordable()):
        block = run_stage("stage3", vec, min((len(blocks) + 1) * cfg.stage3_block_frames, cfg.stage3_frames))
        path = out / f"stage3-{vec.frames}.pt"
        if average is None:
            vec.agent.save(path, meta=policy_meta(controller))
        else:
            average.save(path, meta=policy_meta(controller))
        score = plateau.validate(path, cfg.history, cfg.plateau_validation_frames, cfg.validation)
        blocks.append({**block, "checkpoint": path.name, **score, "best": rule.add(score["objective"])})
    best = blocks[rule.best]
    shutil.copyfile(out / best["checkpoint"], out / "stage3.pt")
    write_checksum(out / "stage3.pt")
    stopped = ("frame limit" if vec.frames >= cfg.stage3_frames else "patience" if rule.stalled else "budget")
    return {"frames": vec.frames, "wall_s": round(time.perf_counter() - t0, 1), "updates": vec.agent.updates,
            "episodes": len(vec.episodes), "stopped": stopped,
            "best_checkpoint": best["checkpoint"], "best_objective": best["objective"],
            "validation_frames": sum(b["validation_frames"] for b in blocks), "blocks": blocks}


class PolyakAverage:
    """A Polyak average of the agent's learning net (TrainerConfig.polyak_window_updates): installed around the
    agent's gradient step, it moves theta_A toward theta_C by 1 / window after every step; ``save`` writes a
    checkpoint whose acting net (q_current) is theta_A, the rest (target net, Adam state, counts) the agent's.
    Such a checkpoint is a policy to run greedily, not one to go on learning from."""

    def __init__(self, agent: DoubleDqnAgent, window: int):
        self.agent, self.weight, self.step = agent, 1.0 / window, agent.update
        self.average = [p.detach().clone() for p in agent.current_params]
        agent.update = self

    def __call__(self, memory, batch_size: int) -> float:
        loss = self.step(memory, batch_size)
        with torch.no_grad():
            torch._foreach_lerp_(self.average, self.agent.current_params, self.weight)
        return loss

    def save(self, path: Path, meta: dict) -> None:
        """The agent's checkpoint with the average as its acting net (the agent's own net left as it was)."""
        params = self.agent.current_params
        with torch.no_grad():
            own = [p.detach().clone() for p in params]
            torch._foreach_copy_(params, self.average)
            try:
                self.agent.save(path, meta={**meta, "acting_net": f"polyak average, window {round(1 / self.weight)}"})
            finally:
                torch._foreach_copy_(params, own)


VALIDATION_SEED0 = 800
"""Validation seeds VALIDATION_SEED0 + t: policies are chosen on them, never trained or evaluated on."""


def validate(policy: Path, history: int, trials: int, frames: int, seed0: int = VALIDATION_SEED0) -> list[dict]:
    """Greedy trials of a policy file (fixed weights, epsilon 0, the DQN alone) in the in-process stack
    on the validation seeds: one TrialMetrics summary each, ended at ``frames`` or at the loss beyond
    recovery."""
    controller = ControllerConfig(history=history, training=False, stage=3)
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, **network_of(DoubleDqnAgent.read_checkpoint(policy))})  # a sweep's widths
    return greedy_trials(lambda: agent_for(controller, dqn, policy), history, trials, frames, seed0)


def greedy_trials(make_agent, history: int, trials: int, frames: int, seed0: int) -> list[dict]:
    """Trials on seeds seed0 + t of the DQN alone (rl_only) acting through ``make_agent()`` (anything
    with the agent's act/epsilon interface) with exploration and learning off."""
    torch.set_num_threads(1)
    controller = ControllerConfig(history=history, training=False, stage=3)
    dqn = DqnConfig(**ROBOT_DQN_DEFAULTS)
    summaries = []
    for t in range(trials):
        cfg = stack_config(controller, dqn, MuxConfig(mode="rl_only"), PidConfig(), "random", seed0 + t)
        stack = InProcessStack(cfg, DqnCore(controller, dqn, cfg.reward, make_agent()))
        summaries.append(stack.run(frames, stop_when_lost=True))
        stack.close()
    return summaries


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m research.dqn.vector_train", description=__doc__,
                                     formatter_class=HelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="folder for checkpoints, train.json, episodes.csv")
    parser.add_argument("--tensorboard", action="store_true",
                        help="write TensorBoard event files of stages 2 and 3 under OUT/tensorboard/")
    add_config_args(parser, TrainerConfig)
    ns = parser.parse_args(argv)
    cfg = config_from_args(TrainerConfig, ns)
    refusal = unknown_levels(cfg.levels)
    if refusal:
        print(f"vector_train: {refusal}", file=sys.stderr)
        return 2
    try:
        report = train(cfg, ns.out, ns.tensorboard)
    except (TensorBoardMissing, EngineUnsupported, BudgetError) as exc:
        print(f"vector_train: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: report[k] for k in ("stage1", "pretrain", "stage2", "stage3") if k in report}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "vector_train"))
