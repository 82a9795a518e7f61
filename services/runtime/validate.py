"""Checks that a decoded message holds only finite numbers, walking lcm-gen's type description."""
from __future__ import annotations

import math

_FLOAT_TYPES = ("float", "double")


def _plan(msg_type: type) -> list[tuple[str, str]]:
    """Per type, the slots to check: ('f', name) scalar float, ('F', name) float array,
    ('m', name) nested message, ('M', name) array of nested messages."""
    plan = []
    for name, typename, dims in zip(msg_type.__slots__, msg_type.__typenames__, msg_type.__dimensions__):
        is_array = dims is not None
        if typename in _FLOAT_TYPES:
            plan.append(("F" if is_array else "f", name))
        elif "." in typename:
            plan.append(("M" if is_array else "m", name))
    return plan


_PLANS: dict[type, list[tuple[str, str]]] = {}


def first_non_finite(msg) -> str | None:
    """Dotted path of the first NaN or infinite field of ``msg``, or None when all are finite."""
    msg_type = type(msg)
    plan = _PLANS.get(msg_type)
    if plan is None:
        plan = _PLANS[msg_type] = _plan(msg_type)
    for kind, name in plan:
        value = getattr(msg, name)
        if kind == "f":
            if not math.isfinite(value):
                return name
        elif kind == "F":
            for i, v in enumerate(value):
                if not math.isfinite(v):
                    return f"{name}[{i}]"
        elif kind == "m":
            bad = first_non_finite(value)
            if bad:
                return f"{name}.{bad}"
        else:
            for i, item in enumerate(value):
                bad = first_non_finite(item)
                if bad:
                    return f"{name}[{i}].{bad}"
    return None
