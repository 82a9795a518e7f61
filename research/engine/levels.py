"""The difficulty levels of the benchmarks as WorldParams overrides (group -> field -> value): the first
benchmark's ladder L0-L6 (results/benchmark/PLAN.md section 3) and the second's candidate control-hard
levels C1-C5 (results/benchmark2/PLAN.md section 4, each value's source there). ``level_world`` builds a
level (an unknown field raises), ``level_sim_flags`` gives the same as the sim service's flags."""
from __future__ import annotations

import dataclasses

from services.runtime.config import replace

LEVELS: dict[str, dict[str, dict[str, object]]] = {
    "L0": {},
    "L1": {"diver": {"forward_speed_m_s": (0.65, 0.775), "lateral_speed_max_m_s": 0.35, "vertical_speed_max_m_s": 0.35,
                     "segment_s": (2.5, 5.0), "turn_rate_max_rad_s": 0.35}},
    "L2": {"water": {"current_max_m_s": (0.5, 0.5, 0.05), "current_variation_m_s": 0.2, "current_period_s": 7.0,
                     "wave_amplitude_m": 0.64, "wave_period_s": 6.7}},
    "L3": {"swimmer": {"buoyancy_coef": 0.975}},
    "L4": {"camera": {"turbidity": 0.6}, "oracle": {"miss_rate_scale": 3.0}},
    "L5": {"swimmer": {"transport_delay_s": 0.5}, "oracle": {"latency_frames": 1}},
}
"""PLAN.md section 3's ladder: per level, WorldParams group -> field -> the level's value (L0: the defaults)."""
LEVELS["L6"] = {g: {k: v for lv in ("L1", "L2", "L3", "L4", "L5") for k, v in LEVELS[lv].get(g, {}).items()}
                for g in ("diver", "water", "swimmer", "camera", "oracle")}
LEVEL_NAMES = {"L0": "nominal", "L1": "diver speed and manoeuvre", "L2": "water: current, gusts, waves",
               "L3": "buoyancy offset", "L4": "turbidity and detector misses", "L5": "actuation delay",
               "L6": "all of them"}
RAISE_STEPS = 2
"""results/benchmark2/PLAN.md section 4's raising rule reaches every factor's bound in 2 steps."""


def control_levels(step: int = 0) -> dict[str, dict[str, dict[str, object]]]:
    """results/benchmark2/PLAN.md section 4's candidates, raised ``step`` times by its rule (dated section of
    2026-12-25, after the first pilot): the diver's forward speed range +0.1 m/s (at most 1.0) and turn rate
    +0.05 rad/s (at most 0.5), the delay +0.1 s (at most 0.9), the autopilot's tau +0.1 s (at most 0.5); the
    failed flipper has no size (C3 is not raised); C5 is C1 + C2 + C3 at the same step."""
    hi = min(0.9 + 0.1 * step, 1.0)
    levels = {
        "C1": {"diver": {"forward_speed_m_s": (round(min(0.6 + 0.1 * step, hi), 3), round(hi, 3)),
                         "lateral_speed_max_m_s": 0.35, "vertical_speed_max_m_s": 0.35, "segment_s": (2.5, 5.0),
                         "turn_rate_max_rad_s": round(min(0.4 + 0.05 * step, 0.5), 3)}},
        "C2": {"swimmer": {"transport_delay_s": round(min(0.7 + 0.1 * step, 0.9), 3)}, "oracle": {"latency_frames": 2}},
        "C3": {"swimmer": {"flipper_faulty": (False, False, False, False, False, True)}},
        "C4": {"swimmer": {"autopilot_tau_s": round(min(0.3 + 0.1 * step, 0.5), 3)}},
    }
    levels["C5"] = {g: {k: v for lv in ("C1", "C2", "C3") for k, v in levels[lv].get(g, {}).items()}
                    for g in ("diver", "swimmer", "oracle")}
    if step == 0:
        return levels
    return {f"{name}+{step}": fields for name, fields in levels.items() if name != "C3"}  # C3 has nothing to raise


CONTROL_LEVELS = control_levels(0)
"""The candidates as first set: diver manoeuvre, delay, the right rear flipper failed, a slower autopilot, and
C5 all of C1-C3; ``control_levels(k)`` names them C1+k ... C5+k."""
CONTROL_LEVEL_NAMES = {"C1": "diver manoeuvre", "C2": "actuation and perception delay", "C3": "a failed flipper",
                       "C4": "a slower autopilot", "C5": "C1 + C2 + C3"}
RAISED_LEVELS = {name: fields for k in range(1, RAISE_STEPS + 1) for name, fields in control_levels(k).items()}
ALL_LEVELS = {**LEVELS, **CONTROL_LEVELS, **RAISED_LEVELS}
BENCHMARK2_TRAINING_LEVELS = ("L0", "C5+2")
"""results/benchmark2/PLAN.md, its dated section on the qualifying level: L0 and the one level that qualified,
every arm's training distribution."""


def level_world(level: str, base=None):
    """The WorldParams of a ladder level: ``base`` (default WorldParams()) with the level's overrides."""
    from sim.core import WorldParams

    world = base or WorldParams()
    groups = {g: replace(getattr(world, g), **fields) for g, fields in ALL_LEVELS[level].items() if fields}
    return dataclasses.replace(world, **groups)


def level_sim_flags(level: str) -> list[str]:
    """The level as the sim service's argument tokens (a tuple field: its values as separate tokens); on the
    bus each token is one ``--extra sim:TOKEN``."""
    out: list[str] = []
    for fields in ALL_LEVELS[level].values():
        for name, value in fields.items():
            out += ["--" + name.replace("_", "-"), *(str(v) for v in (value if isinstance(value, tuple) else (value,)))]
    return out


def unknown_levels(levels) -> str | None:
    """A command's one-line refusal of level names this module does not know (None: all known)."""
    unknown = [lv for lv in levels if lv not in ALL_LEVELS]
    return f"unknown level(s) {', '.join(unknown)}; known: {', '.join(ALL_LEVELS)}" if unknown else None
