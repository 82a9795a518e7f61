"""The yaw / pitch PID gains configured before the equal-tuning search (results/benchmark/PLAN.md section 7,
results/pid_tune): the centre of that search and its candidate 0, and the teacher that drives stages 1 and 2
of the DQN curriculum (random-setpoint data, shared control) for every committed policy. The robot's PID runs
the searched gains (services/pid/core.py PidConfig); these stay so that the search and the training reproduce."""
from __future__ import annotations

from services.pid.core import PidConfig
from services.runtime.config import replace

PRE_SEARCH_GAINS = {"yaw_kp": 0.6, "yaw_ki": 0.05, "yaw_kd": 0.08, "pitch_kp": 0.6, "pitch_ki": 0.05, "pitch_kd": 0.08}
"""PidConfig's yaw / pitch gains until 2026-12-17 (hand-set; the earlier grid search ranked them 100th of 384)."""


GRID_SEARCH_BEST = {"yaw_kp": 1.5, "yaw_kd": 0.2, "pitch_kp": 1.0, "pitch_kd": 0.2}
"""The earlier grid search's best (research.studies.pid_search --out results/pid_search, its best.json of
2026-12-14, commit f9cda61; ki as configured): candidate 1 of the equal-tuning search. A constant here, since code
reads no input from results/."""


def pre_search_pid(**fields) -> PidConfig:
    """PidConfig with the pre-search gains (and ``fields``)."""
    return replace(PidConfig(), **PRE_SEARCH_GAINS, **fields)


TEACHERS = ("pre-search", "installed")
"""The curriculum's teachers (research.dqn.vector_train --teacher): the pre-search gains, the paper arm's and every
committed policy's, or the installed tuned gains (services/pid/gains.json with its provenance: PidConfig's
defaults), results/benchmark2/PLAN.md's "tuned PID as the curriculum's teacher"."""


def teacher_pid(teacher: str, **fields) -> PidConfig:
    """The PidConfig of the curriculum's ``teacher`` (TEACHERS), with ``fields``."""
    if teacher not in TEACHERS:
        raise ValueError(f"teacher {teacher!r}: one of {', '.join(TEACHERS)}")
    return pre_search_pid(**fields) if teacher == "pre-search" else replace(PidConfig(), **fields)


def pid_service_flags(gains: dict) -> list[str]:
    """The launcher's ``--extra pid:--name=value`` arguments that make the PID service run ``gains``."""
    return [part for name, value in gains.items() for part in ("--extra", f"pid:--{name.replace('_', '-')}={value}")]
