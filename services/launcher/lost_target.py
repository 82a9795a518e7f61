"""What a trial does when the target is lost beyond recovery, in one place for the bus launcher
(``--on-lost``) and the in-process trainers: the scenario restarts with a seed derived from the
trial's seed and the number of restarts so far."""
from __future__ import annotations

from services.launcher.metrics import TrialMetrics

RESET_SEED_STRIDE = 1000
"""Seed step between a trial's scenario restarts: restart k of trial seed s runs seed s + 1000 k."""


def lost_beyond_recovery_now(metrics: TrialMetrics) -> bool:
    """True on the one frame at which the target has been lost for more than the limit in a row."""
    return metrics.lost_run == metrics.lost_limit_frames + 1


def reset_seed(trial_seed: int, resets_before: int) -> int:
    """Scenario seed of the next restart after ``resets_before`` earlier ones."""
    return trial_seed + RESET_SEED_STRIDE * (resets_before + 1)
