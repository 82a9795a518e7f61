"""Study 2's changes of the robot model (results/study2/PLAN.md section 2), as SwimmerParams fields: one place for
the study, the PID re-tuning on the changed model and the tests of the trainer under them."""
from __future__ import annotations

import dataclasses

from sim.core import WorldParams
from sim.params import FLIPPERS

MODEL_CHANGES = {
    "damping_x3_negative_buoyancy": {"angular_damping_scale": 3.0, "buoyancy_coef": 0.97},
    "right_rear_flipper_failed": {"flipper_faulty": tuple(f == "right_rear" for f in FLIPPERS)},
}
"""Condition -> SwimmerParams overrides: the paper's 'increased angle damping' with a robot that sinks (3x the
angular drag, buoyancy 0.97 m g), and the right rear flipper giving no thrust."""


NOMINAL = "nominal"
"""The unchanged robot: the drift control's condition (results/study2/PLAN.md, 2026-12-25)."""
LADDERS = {
    "damping": tuple((f"damping_x{k:g}", {"angular_damping_scale": float(k)},
                      f"{k:g}x the angular drag (the paper's 'increased angle damping'; a payload's or a tether's "
                      "added drag, a design assumption)") for k in (2, 3, 4, 6)),
    "buoyancy": tuple((f"buoyancy_{b:g}", {"buoyancy_coef": b},
                       f"buoyancy {b:g} of the weight: a trim error of {100 * (1 - b):g}% (payload changes make errors "
                       "of a few percent of an Aqua's weight)") for b in (0.99, 0.97, 0.95, 0.93)),
    "flipper": (("flipper_right_rear", {"flipper_faulty": tuple(f == "right_rear" for f in FLIPPERS)},
                 "the right rear flipper gives no thrust (a failed actuator)"),
                ("flipper_both_rear", {"flipper_faulty": tuple(f in ("left_rear", "right_rear") for f in FLIPPERS)},
                 "both rear flippers give no thrust")),
}
"""Study 2's severity ladders (PLAN.md, 2026-12-25): per change its rungs in order (name, SwimmerParams overrides,
the rung's reason); the pilot takes the first rung that hurts the frozen policy enough."""
KNOWN_CHANGES = {**MODEL_CHANGES, NOMINAL: {},
                 **{name: overrides for rungs in LADDERS.values() for name, overrides, _why in rungs}}
"""Every condition by name: the first design's, the nominal robot and the ladders' rungs."""


def changed_world(world: WorldParams, change: str | None) -> WorldParams:
    """``world`` with the swimmer of condition ``change`` (None: unchanged); ValueError for an unknown one."""
    if change is None:
        return world
    if change not in KNOWN_CHANGES:
        raise ValueError(f"unknown model change {change!r}; valid: {', '.join(KNOWN_CHANGES)}")
    return dataclasses.replace(world, swimmer=dataclasses.replace(world.swimmer, **KNOWN_CHANGES[change]))


def launcher_flags(change: str) -> list[str]:
    """The condition as services.launcher flags (the bus runs of study 2's engine check)."""
    fields = KNOWN_CHANGES[change]
    flags: list[str] = []
    for name, value in fields.items():
        if name == "flipper_faulty":
            flags += [x for f, bad in zip(FLIPPERS, value) if bad for x in ("--faulty-flipper", f)]
        else:
            flags += ["--" + name.replace("_", "-"), str(value)]
    return flags
