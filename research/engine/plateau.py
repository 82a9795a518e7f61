"""Training to plateau (results/benchmark/PLAN.md section 8): the validation objective that picks DQN
checkpoints (and, in section 7, PID gains), and the patience rule that ends stage 3.

The validation set: 10 greedy trials of 9,000 frames that go on after a loss beyond recovery (the scenario
reset, as the bus launcher's ``--on-lost reset``), seeds 800-804 at the nominal level L0 and 805-809 at L6 (all
of the ladder's factors) so that the ranking sees losses; on the batched engine
(research.engine.trials.batched_continuing_trials). The objective, lower is better, compared
lexicographically: (250-frame loss events, 100-frame events, 20-frame events, -(mean yaw + mean pitch
immediate reward) / 2), events summed over the set, rewards the mean over its trials.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from research import loss_events as le
from research.engine.levels import BENCHMARK2_TRAINING_LEVELS, level_world
from research.engine.trials import batched_continuing_trials

VALIDATION_SETS = (("L0", tuple(range(800, 805))), ("L6", tuple(range(805, 810))))
"""(ladder level, validation seeds) of the validation set (PLAN.md sections 6 and 7)."""
VALIDATION_FRAMES = 9000
"""Frames of each validation trial (PLAN.md section 7)."""


def objective(records: list[dict]) -> tuple[int, int, int, float]:
    """The plan's validation objective of trial records (research.engine.trials.trial_record)."""
    events = [sum(r["loss_events"][str(t)]["events"] for r in records) for t in sorted(le.THRESHOLDS, reverse=True)]
    reward = float(np.mean([(r["immediate_reward_yaw"] + r["immediate_reward_pitch"]) / 2 for r in records]))
    return (*events, -reward)


def control_objective(records: list[dict]) -> tuple[int, int, int, float]:
    """results/benchmark2/PLAN.md section 7's objective: ``objective`` with control-caused events only
    (the records' loss_causes)."""
    events = [sum(r["loss_causes"][str(t)]["control"] for r in records) for t in sorted(le.THRESHOLDS, reverse=True)]
    reward = float(np.mean([(r["immediate_reward_yaw"] + r["immediate_reward_pitch"]) / 2 for r in records]))
    return (*events, -reward)


def benchmark2_validation_sets(levels: tuple[str, ...], trials: int = 100) -> tuple[tuple[str, tuple[int, ...]], ...]:
    """results/benchmark2/PLAN.md section 7's validation set on ``levels``: the ``trials`` trials on seeds
    40,800 + j, trial j at level j mod len(levels) (100: section 7's 10 hours; 20: the best-shot screen's 2)."""
    return tuple((lv, tuple(40_800 + j for j in range(trials) if j % len(levels) == k)) for k, lv in enumerate(levels))


VALIDATION_DESIGNS = {"benchmark": (VALIDATION_SETS, objective),
                      "benchmark2": (benchmark2_validation_sets(BENCHMARK2_TRAINING_LEVELS), control_objective),
                      "benchmark2-screen": (benchmark2_validation_sets(BENCHMARK2_TRAINING_LEVELS, 20),
                                            control_objective)}
"""Validation set and objective by benchmark: the first (L0 and L6, all causes), the second (L0 and C5+2, the
control-caused objective; results/benchmark2/PLAN.md section 7) and the second's best-shot screen (its first 20
trials, 2 hours; PLAN.md section 6, arm 3)."""


def validate(policy, history: int, frames: int = VALIDATION_FRAMES, design: str = "benchmark") -> dict:
    """The validation set's trials of a greedy policy (a checkpoint path) under ``design``
    (VALIDATION_DESIGNS): the objective, its parts per level and the frames simulated."""
    sets, rank = VALIDATION_DESIGNS[design]
    records, per_level = [], {}
    for level, seeds in sets:
        level_records = batched_continuing_trials(policy, history, seeds, frames, world=level_world(level))
        per_level[level] = list(rank(level_records))
        records += level_records
    return {"objective": list(rank(records)), "per_level": per_level, "validation_frames": frames * len(records)}


def validate_pids(pids: list, frames: int = VALIDATION_FRAMES, model_change: str | None = None,
                  sets=VALIDATION_SETS, rank=objective) -> list[dict]:
    """``validate`` for PID gains (PidConfigs differing in the yaw / pitch gains), every candidate's trials of a
    level side by side in one batch; ``model_change``: study 2's changed robot (research/engine/model_changes.py)
    at every level; ``sets`` the (level, seeds) of the validation set and ``rank`` its objective."""
    from research.engine.model_changes import changed_world

    out = [{"records": [], "per_level": {}} for _ in pids]
    for level, seeds in sets:
        records = batched_continuing_trials(None, 20, [s for _ in pids for s in seeds], frames, mode="pid_only",
                                            world=changed_world(level_world(level), model_change),
                                            pid=[p for p in pids for _ in seeds])
        for k, o in enumerate(out):
            mine = records[k * len(seeds):(k + 1) * len(seeds)]
            o["per_level"][level] = list(rank(mine))
            o["records"] += mine
    return [{"objective": list(rank(o["records"])), "per_level": o["per_level"],
             "validation_frames": frames * len(o["records"])} for o in out]


@dataclass
class Plateau:
    """The patience rule: training stops when ``patience`` successive checkpoints do not improve on the best
    so far (lexicographically lower objective; a tie is no improvement, so the earlier checkpoint stays best)."""

    patience: int
    best: int | None = None
    """Index of the best checkpoint so far."""
    objectives: list[tuple] = field(default_factory=list)

    def add(self, value) -> bool:
        """Records the next checkpoint's objective; True when it is the new best."""
        value = tuple(value)
        self.objectives.append(value)
        if self.best is None or value < self.objectives[self.best]:
            self.best = len(self.objectives) - 1
            return True
        return False

    @property
    def stalled(self) -> bool:
        return self.best is not None and len(self.objectives) - 1 - self.best >= self.patience
